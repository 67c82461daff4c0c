"""Solver variants on chosen suite instances and seeds: the tuning and held-out cases no README table uses.

``mpc-track suite`` runs instances 0..N-1 (the README's tables); defaults are chosen on other instances
and seeds (docs/design.md), which this runs.  Per variant and family: runs with a collision (collisions),
stalled runs (position error over 1 m on more than 10 % of the steps, as the suite counts them), mean
closed-loop cost and the pooled step time median / p99 / max (ms).  One process, variants one after the
other: compare step times within one output.

    python benchmarks/suite_cases.py "ipopt[terminal=gpi],ipopt[terminal=gpi,candidates=true]" \\
        --families on-path,field --instances 10,11,12,13 --seeds 1000,1001,1002 [--steps N] [--max-step-ms D]
"""

from __future__ import annotations

import sys

import numpy as np
from _common import add_steps, parser, print_blocks

from mpc import make_controller, simulate
from mpc.experiments.runner import solver_specs
from mpc.results.core import table
from mpc.suite import FAMILIES
from mpc.suite.report import STALL_FRACTION, stall_fraction


def main(argv: list[str] | None = None) -> int:
    ap = parser(__doc__)
    ap.add_argument("solvers", help="comma-separated variants, e.g. 'osqp,osqp[candidates=true]'")
    ap.add_argument("--families", default="on-path,field,gate,crossing,waypoints")
    ap.add_argument("--instances", default="10,11,12,13")
    ap.add_argument("--seeds", default="1000,1001,1002")
    ap.add_argument("--max-step-ms", type=float, help="deadline mode, as simulate(max_step_ms=D)")
    add_steps(ap)
    args = ap.parse_args(argv)
    instances = [int(i) for i in args.instances.split(",")]
    seeds = [int(s) for s in args.seeds.split(",")]
    rows = []
    for spec in solver_specs(args.solvers):
        for family in args.families.split(","):
            hit, collisions, stalls, costs, ms = 0, 0, 0, [], []
            for i in instances:
                scenario = FAMILIES[family](i)
                if args.steps:
                    scenario = scenario.replace(steps=args.steps)
                controller = make_controller(spec.solver, scenario, **dict(spec.options))
                for seed in seeds:
                    run = simulate(scenario, controller, seed=seed, max_step_ms=args.max_step_ms)
                    hit += run.metrics["collisions"] > 0
                    collisions += run.metrics["collisions"]
                    stalls += stall_fraction(run) > STALL_FRACTION
                    costs.append(run.metrics["closed_loop_cost"])
                    ms.append(run.step_ms)
            t = np.concatenate(ms)
            step = f"{np.median(t):.2f} / {np.percentile(t, 99):.2f} / {t.max():.2f}"
            rows.append([spec.label, family, f"{hit} ({collisions})", stalls, f"{np.mean(costs):.1f}", step])
    head = [
        "variant",
        "family",
        "runs with a collision (collisions)",
        "stalled",
        "mean cost",
        "step median / p99 / max",
    ]
    print_blocks(table(head, rows))
    return 0


if __name__ == "__main__":
    sys.exit(main())
