"""Step-time overhead of the chance constraints: median step with ``risk`` on over the median without.

For each solver, two controllers on the default scenario, one without chance constraints and one
with ``risk`` (``margin_floor=0``, the study's setting), run seed by seed, interleaved in one process
(seed s: off, on, then the next seed), so both see the same machine load.  Per seed, the ratio of
the two runs' median step times; printed: the medians of both and their ratio per seed, then the
median of the ratios per solver.  Wall clock on a shared machine: read the ratios, not the times.

    python examples/benchmark_chance.py
    python examples/benchmark_chance.py --solvers osqp,ipopt --seeds 5 --risk 0.005
"""

from __future__ import annotations

import argparse
import os
import sys

import numpy as np

from mpc import Scenario, make_controller, simulate


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--solvers", default="osqp,ipopt", help="comma-separated CECs")
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--first-seed", type=int, default=10)
    ap.add_argument("--risk", type=float, default=0.005)
    ap.add_argument("--margin-floor", type=float, default=0.0)
    ap.add_argument(
        "--steps",
        type=int,
        default=int(os.environ["MPC_EXAMPLE_STEPS"]) if "MPC_EXAMPLE_STEPS" in os.environ else None,
        help="shorten every run to this many steps",
    )
    args = ap.parse_args(argv)
    scenario = Scenario.default() if args.steps is None else Scenario.default().replace(steps=args.steps)
    seeds = range(args.first_seed, args.first_seed + args.seeds)
    print("| solver | seed | median off (ms) | median on (ms) | on / off |")
    print("|---|---|---|---|---|")
    summary = []
    for solver in args.solvers.split(","):
        off = make_controller(solver, scenario)
        on = make_controller(solver, scenario, risk=args.risk, margin_floor=args.margin_floor)
        ratios = []
        for seed in seeds:
            m_off = float(np.median(simulate(scenario, off, seed=seed).step_ms))
            m_on = float(np.median(simulate(scenario, on, seed=seed).step_ms))
            ratios.append(m_on / m_off)
            print(f"| {solver} | {seed} | {m_off:.3f} | {m_on:.3f} | {ratios[-1]:.3f} |", flush=True)
        summary.append(f"{solver}: median of the ratios {np.median(ratios):.3f} ({len(ratios)} seeds)")
    print("\n".join(summary))
    return 0


if __name__ == "__main__":
    sys.exit(main())
