"""Solver step-time benchmarks (pytest-benchmark); not part of the default run.

    python -m pytest tests/test_timing.py -m benchmark --benchmark-enable

Each benchmark times the controller call alone, walking along the states of a
recorded default-scenario run (seed 10) so that warm starts behave as in closed
loop, after 20 warm-up steps.  No assertion is made on wall time.
"""

from __future__ import annotations

import pytest

from mpc.registry import make_controller
from mpc.scenario import Scenario
from mpc.simulate import simulate

pytestmark = pytest.mark.benchmark
WARMUP = 20


@pytest.fixture(scope="module")
def states():
    sc = Scenario.default()
    return simulate(sc, make_controller("osqp", sc)).states


def _bench(benchmark, solver: str, states, horizon: int = 10):
    sc = Scenario.default().replace(cost={"horizon": horizon})
    controller = make_controller(solver, sc)
    k = iter(range(len(states) - 1))

    def step():
        i = next(k)
        controller(i, states[i])

    for _ in range(WARMUP):
        step()
    benchmark.extra_info.update(solver=solver, horizon=horizon)
    benchmark.pedantic(step, rounds=len(states) - 1 - WARMUP, iterations=1)


@pytest.mark.parametrize("solver", ["osqp", "ipopt"])
def test_step_time_default_horizon(benchmark, solver, states):
    _bench(benchmark, solver, states)


@pytest.mark.parametrize("horizon", [5, 20, 40, 80])
@pytest.mark.parametrize("solver", ["osqp", "ipopt"])
def test_step_time_scaling(benchmark, solver, horizon, states):
    _bench(benchmark, solver, states, horizon)


@pytest.mark.parametrize("backend", ["daqp", "piqp", "clarabel", "proxqp"])
def test_step_time_qpsolvers(benchmark, backend, states):
    import qpsolvers

    if backend not in qpsolvers.available_solvers:
        pytest.skip(f"{backend} is not installed")
    _bench(benchmark, f"qpsolvers:{backend}", states)
