"""Benchmark: the GPI value as the MPCs' terminal cost (docs/design.md, "GPI terminal value").

    python -m lab.benchmarks.terminal default  # default scenario, 20 seeds: T = 5 / 10, with and without V
    python -m lab.benchmarks.terminal build    # build time, peak memory of a controller with V (policy cached)
    python -m lab.benchmarks.terminal step     # seeds 10-11: ipopt, fatrop, osqp, with or without V

Runs are sequential, in one process, so the step times of different rows are comparable with
each other (not with another machine or another load).  One JSON line per row.  The trap layouts
(a disc on the path: plain, candidate plans, the terminal value, GPI alone) are
``python -m lab.benchmarks.trap_layouts``.
"""

from __future__ import annotations

import json
import sys
import time
from typing import Any

import numpy as np

from mpc.registry import make_controller
from mpc.scenario import Scenario
from mpc.simulate import simulate

from .common import env_steps


def row(label: str, scenario: Scenario, solver: str, seeds: range, **options: Any) -> dict[str, Any]:
    """One controller over ``seeds``: mean closed-loop cost, collision steps, failures, step times."""
    costs, coll, steps, fails = [], 0, [], 0
    controller = make_controller(solver, scenario, **options)
    for seed in seeds:
        r = simulate(scenario, controller, seed=seed)
        s = r.summary()
        costs.append(s["closed_loop_cost"])
        coll += int(s["collisions"])
        fails += int(s["solver_failures"])
        steps.extend(np.asarray(r.step_ms, dtype=float).tolist())
    out = {
        "case": label,
        "solver": solver,
        **options,
        "T": scenario.cost.horizon,
        "seeds": len(seeds),
        "mean_cost": float(np.mean(costs)),
        "collision_steps": coll,
        "solver_failures": fails,
        "step_median_ms": float(np.median(steps)),
        "step_p99_ms": float(np.percentile(steps, 99)),
    }
    print(json.dumps(out), flush=True)
    return out


def _base() -> Scenario:
    steps = env_steps()
    return Scenario.default() if steps is None else Scenario.default().replace(steps=steps)


def default() -> None:
    base = _base()
    for T, terminal in ((10, "quadratic"), (5, "gpi"), (10, "gpi"), (5, "quadratic")):
        row("default", base.replace(cost={"horizon": T}), "ipopt", range(20), terminal=terminal)


def step() -> None:
    for solver in ("ipopt", "fatrop", "osqp"):
        for terminal in ("quadratic", "gpi"):
            row("default", _base(), solver, range(10, 12), terminal=terminal)


def build() -> None:
    from dp.policy import peak_memory_mb

    sc = _base()
    make_controller("ipopt", sc, terminal="gpi")  # make sure the policy is in the cache
    before = peak_memory_mb()
    for solver in ("ipopt", "osqp"):
        t0 = time.perf_counter()
        make_controller(solver, sc, terminal="gpi")
        out = {"solver": solver, "build_s": time.perf_counter() - t0, "peak_memory_mb": peak_memory_mb()}
        print(json.dumps({**out, "peak_before_mb": before}), flush=True)


CASES = {"default": default, "build": build, "step": step}

if __name__ == "__main__":
    if sys.argv[1:] in (["-h"], ["--help"]):
        print(__doc__)
        sys.exit(0)
    if len(sys.argv) != 2 or sys.argv[1] not in CASES:
        sys.exit(f"usage: python -m lab.benchmarks.terminal {'|'.join(CASES)}\n\n{__doc__}")
    CASES[sys.argv[1]]()
