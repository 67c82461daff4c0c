"""Bounded control steps (issue 14): the start-up solve before the loop, per-step QP/iteration budgets, deadlines.

Budgets are checked by counting (QPs per step from ``Decision.extras["qp_solves"]``, OSQP iterations, the
limits handed to OSQP), never by wall time; the timing checks are ``@pytest.mark.benchmark``.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from mpc.controllers.base import DEADLINE_OVERHEAD_MS
from mpc.controllers.qp.backends import OSQPBackend
from mpc.registry import make_controller
from mpc.scenario import load_scenario
from mpc.simulate import simulate

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def trap():
    """A disc centred on a circular reference: RTI steps whose u_0 jumps (converged re-solves) happen here."""
    return load_scenario(ROOT / "scenarios" / "circle_trap.toml").replace(steps=60)


def _decisions(controller):
    """Record every decision the controller returns (``simulate`` keeps only some of their fields)."""
    seen = []
    call = controller.__call__

    class Recording(type(controller)):
        def __call__(self, k, x, max_step_ms=None):
            d = call(k, x, max_step_ms)
            seen.append(d)
            return d

    controller.__class__ = Recording
    return seen


def test_warm_up_is_step_0_of_a_fresh_controller(default_scenario):
    sc = default_scenario.replace(steps=3)
    fresh = make_controller("osqp", sc)
    first = fresh(0, np.array(sc.start))     # no warm_up: the cold start runs in the call
    c = make_controller("osqp", sc)
    r = simulate(sc, c)                      # warm_up computes step 0 before the loop
    np.testing.assert_array_equal(r.controls[0], first.u)
    assert r.iterations[0] == first.iterations and r.status[0] == first.status
    # the warmed-up decision is used once, for that very state: a second call at k = 0 solves again
    c.reset()
    c.warm_up(np.array(sc.start))
    assert c._first_step is not None
    c(0, np.array(sc.start) + 1e-3)
    assert c._first_step is None


def test_step_qps_bounds_every_step_and_the_rest_carries_over(trap):
    free = make_controller("osqp", trap)
    seen_free = _decisions(free)
    simulate(trap, free, seed=10)
    # seen[0]: warm_up's start-up solve, seen[1]: step 0 handing it out
    assert max(d.extras.get("qp_solves", 0) for d in seen_free[2:]) > 3   # converged re-solves, unbounded

    bounded = make_controller("osqp", trap, step_qps=3)
    seen = _decisions(bounded)
    r = simulate(trap, bounded, seed=10)
    assert max(d.extras.get("qp_solves", 0) for d in seen[2:]) <= 3
    assert any("budget" in s for s in r.status)                           # and trajectory.csv says where
    assert r.summary()["collisions"] == 0


def test_step_iters_caps_osqp_iterations_per_step(trap):
    c = make_controller("osqp", trap, step_iters=300)
    r = simulate(trap, c, seed=10)
    assert r.iterations[1:].max() <= 300
    assert (make_controller("osqp", trap).Options.build("osqp", {}).step_iters == 0)   # off by default


def test_the_deadline_reaches_osqp_as_its_time_limit(default_scenario, monkeypatch):
    sc = default_scenario.replace(steps=6)
    limits = []
    solve = OSQPBackend.solve

    def spy(self, point, z0, y0, max_iter=None, time_limit=None):
        limits.append(time_limit)
        return solve(self, point, z0, y0, max_iter, time_limit)

    monkeypatch.setattr(OSQPBackend, "solve", spy)
    c = make_controller("osqp", sc)
    assert c.honours_deadline and not make_controller("qpsolvers:clarabel", sc).honours_deadline
    simulate(sc, c, max_step_ms=50.0)
    in_loop = [t for t in limits if t is not None]
    assert in_loop and all(0 < t < 50e-3 for t in in_loop)
    assert None in limits   # the start-up solve (warm_up) has no deadline


def test_a_deadline_cut_applies_the_previous_plan_and_keeps_it_as_the_nominal(default_scenario, monkeypatch):
    """An RTI QP stopped by its limit: the previous plan's next control, marked; the next step goes on from it."""
    sc = default_scenario.replace(steps=8)
    c = make_controller("osqp", sc, step_iters=1)   # every in-loop QP is cut after one iteration
    r = simulate(sc, c)
    assert r.ok[0] and not r.ok[1:].any()
    assert all(s.startswith("budget") for s in r.status[1:])
    assert r.fallback[1:] == [f"previous plan, step +{i}" for i in range(1, 8)]
    assert c._z is not None   # carried over, never a cold start while the plan lasts


@pytest.mark.benchmark
@pytest.mark.parametrize("deadline_ms", [1.0])
def test_osqp_meets_its_deadline(default_scenario, deadline_ms):
    for seed in range(10, 15):
        r = simulate(default_scenario, make_controller("osqp", default_scenario), seed=seed,
                     max_step_ms=deadline_ms)
        assert r.step_ms.max() <= deadline_ms + DEADLINE_OVERHEAD_MS
        assert r.summary()["collisions"] == 0
