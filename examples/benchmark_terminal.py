"""Benchmark: the GPI value as the MPCs' terminal cost (docs/design.md, "GPI value as terminal cost").

    python examples/benchmark_terminal.py traps     # circle_trap, figure8_crossing: 10 seeds each
    python examples/benchmark_terminal.py default   # default scenario, 20 seeds: T = 5 / 10, with and without V
    python examples/benchmark_terminal.py build     # build time and peak memory of a controller with V (policy cached)
    python examples/benchmark_terminal.py step  # default scenario, seeds 10-11: ipopt, fatrop, osqp, with or without V

Runs are sequential, in one process, so the step times of different rows are comparable with
each other (not with another machine or another load).  One JSON line per row.
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from mpc.registry import make_controller  # noqa: E402
from mpc.scenario import Scenario, load_scenario  # noqa: E402
from mpc.simulate import simulate  # noqa: E402


def row(label: str, scenario: Scenario, solver: str, seeds: range, **options: Any) -> dict[str, Any]:
    """One controller over ``seeds``: mean closed-loop cost, collision steps, failures, step times."""
    costs, coll, steps, fails = [], 0, [], 0
    controller = make_controller(solver, scenario, **options)
    for seed in seeds:
        sc = scenario.replace(noise={"seed": seed})
        controller.scenario = sc
        r = simulate(sc, controller)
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


def traps() -> None:
    for name in ("circle_trap", "figure8_crossing"):
        sc = load_scenario(str(ROOT / "scenarios" / f"{name}.toml"))
        seeds = range(10)
        for solver in ("ipopt", "osqp"):
            for terminal in ("quadratic", "gpi"):
                row(sc.name, sc, solver, seeds, terminal=terminal)
        row(sc.name, sc, "gpi", seeds)


def default() -> None:
    base = load_scenario(None)
    seeds = range(20)
    for T, terminal in ((10, "quadratic"), (5, "gpi"), (10, "gpi"), (5, "quadratic")):
        row("default", base.replace(cost={"horizon": T}), "ipopt", seeds, terminal=terminal)


def step() -> None:
    base = load_scenario(None)
    for solver in ("ipopt", "fatrop", "osqp"):
        for terminal in ("quadratic", "gpi"):
            row("default", base, solver, range(10, 12), terminal=terminal)


def build() -> None:
    from dp.policy import peak_memory_mb

    sc = load_scenario(None)
    make_controller("ipopt", sc, terminal="gpi")  # make sure the policy is in the cache
    before = peak_memory_mb()
    for solver in ("ipopt", "osqp"):
        t0 = time.perf_counter()
        make_controller(solver, sc, terminal="gpi")
        print(
            json.dumps(
                {
                    "solver": solver,
                    "build_s": time.perf_counter() - t0,
                    "peak_memory_mb": peak_memory_mb(),
                    "peak_before_mb": before,
                }
            ),
            flush=True,
        )


CASES = {"traps": traps, "default": default, "build": build, "step": step}

if __name__ == "__main__":
    if len(sys.argv) != 2 or sys.argv[1] not in CASES:
        sys.exit(f"usage: python examples/benchmark_terminal.py {'|'.join(CASES)}")
    CASES[sys.argv[1]]()
