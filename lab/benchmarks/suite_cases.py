"""Solver variants on named sets of suite cases: the tuning and held-out cases no published table uses.

``mpc-track suite`` and the results page run instances 0..N-1 (the report runs); defaults are chosen on
the *tuning* cases and checked on the *held-out* ones (docs/design.md), which this runs:

- ``--cases tuning``: instances 10-13 of each family, seeds 1000-1002, and the default scenario at seeds
  1000-1009;
- ``--cases held-out``: instances 5-7, seeds 100-101, and the default scenario at seeds 200-209;
- or ``--instances``, ``--seeds`` and ``--default-seeds`` of your own.

Per variant and family (and pooled over the families given, ``all``): runs with a collision (collisions),
stalled runs (position error over 1 m on more than 10 % of the steps, as the suite counts them), mean
closed-loop cost and its mean ratio to the yardstick's on the same case and seed (``--yardstick``, gpi by
default), OSQP/IPOPT iterations a step, and the pooled step time median / p99 / max (ms).  Costs do not
depend on ``--workers``; step times do (compare them within one output, on a quiet machine).

    python -m lab.benchmarks.suite_cases "osqp,osqp-gpi,ipopt-gpi" --cases tuning --workers 2
    python -m lab.benchmarks.suite_cases "ipopt[terminal=gpi]" --families on-path,field --instances 10,11 --seeds 1000
"""

from __future__ import annotations

import multiprocessing
import sys
from concurrent.futures import ProcessPoolExecutor

import numpy as np

from ..results.core import table
from .common import add_steps, parser, print_blocks

TRAPS = "on-path,field,gate,crossing,waypoints"
#: the named sets: (instances, seeds, default-scenario seeds)
CASES = {
    "tuning": ((10, 11, 12, 13), (1000, 1001, 1002), tuple(range(1000, 1010))),
    "held-out": ((5, 6, 7), (100, 101), tuple(range(200, 210))),
}
DEFAULT = "default scenario"


def _runs(job: tuple[str, str, int, tuple[int, ...], int | None]) -> list[dict]:
    """One variant on one case (a family's instance, or the default scenario) over its seeds."""
    from mpc import Scenario, make_controller, simulate
    from mpc.experiments.runner import solver_spec
    from mpc.suite import FAMILIES
    from mpc.suite.report import STALL_FRACTION, stall_fraction

    label, family, instance, seeds, steps = job
    scenario = Scenario.default() if family == DEFAULT else FAMILIES[family](instance)
    if steps:
        scenario = scenario.replace(steps=steps)
    spec = solver_spec(label)
    controller = make_controller(spec.solver, scenario, **dict(spec.options))
    out = []
    for seed in seeds:
        run = simulate(scenario, controller, seed=seed)
        out.append(
            {
                "label": label,
                "case": (family, instance, seed),
                "cost": run.metrics["closed_loop_cost"],
                "collisions": run.metrics["collisions"],
                "stalled": stall_fraction(run) > STALL_FRACTION,
                "iterations": float(np.mean(np.maximum(run.iterations[1:], 0))),
                "ms": run.step_ms,
            }
        )
    return out


def main(argv: list[str] | None = None) -> int:
    ap = parser(__doc__)
    ap.add_argument("solvers", help="comma-separated variants, e.g. 'osqp,osqp-gpi,ipopt[terminal=gpi]'")
    ap.add_argument("--cases", choices=sorted(CASES), help="a named set of cases (instances, seeds, default seeds)")
    ap.add_argument("--families", default=TRAPS, help=f"comma-separated suite families (default {TRAPS})")
    ap.add_argument("--instances", help="comma-separated instances (default: the tuning set's)")
    ap.add_argument("--seeds", help="comma-separated seeds per instance (default: the tuning set's)")
    ap.add_argument("--default-seeds", help="first-last seeds of the default scenario too, e.g. 1000-1009")
    ap.add_argument("--yardstick", default="gpi", help="costs are also given over this variant's (default gpi)")
    ap.add_argument("--workers", type=int, default=1, help="local processes (costs do not depend on it)")
    add_steps(ap)
    args = ap.parse_args(argv)
    inst, seeds, dseeds = CASES[args.cases or "tuning"]
    if args.instances:
        inst = tuple(int(i) for i in args.instances.split(","))
    if args.seeds:
        seeds = tuple(int(s) for s in args.seeds.split(","))
    if args.default_seeds:
        a, _, b = args.default_seeds.partition("-")
        dseeds = tuple(range(int(a), int(b or a) + 1))
    elif not args.cases:
        dseeds = ()
    from mpc.experiments.runner import solver_specs

    labels = list(dict.fromkeys([args.yardstick, *(s.label for s in solver_specs(args.solvers))]))
    families = args.families.split(",")
    jobs = [(label, f, i, seeds, args.steps) for label in labels for f in families for i in inst]
    jobs += [(label, DEFAULT, 0, dseeds, args.steps) for label in labels if dseeds]
    if args.workers > 1:
        with ProcessPoolExecutor(args.workers, mp_context=multiprocessing.get_context("spawn")) as pool:
            results = [r for chunk in pool.map(_runs, jobs) for r in chunk]
    else:
        results = [r for job in jobs for r in _runs(job)]
    yard = {r["case"]: r["cost"] for r in results if r["label"] == args.yardstick}
    groups = [*families, "all", *([DEFAULT] if dseeds else [])]
    rows = []
    for label in labels:
        for group in groups:
            mine = [
                r
                for r in results
                if r["label"] == label and (r["case"][0] == group or (group == "all" and r["case"][0] != DEFAULT))
            ]
            ms = np.concatenate([r["ms"] for r in mine])
            rows.append(
                [
                    label,
                    group,
                    f"{sum(r['collisions'] > 0 for r in mine)} ({sum(r['collisions'] for r in mine)})",
                    sum(r["stalled"] for r in mine),
                    f"{np.mean([r['cost'] for r in mine]):.1f}",
                    f"{np.mean([r['cost'] / yard[r['case']] for r in mine]):.3f}",
                    f"{np.mean([r['iterations'] for r in mine]):.0f}",
                    f"{np.median(ms):.2f} / {np.percentile(ms, 99):.2f} / {ms.max():.2f}",
                ]
            )
    head = [
        "variant",
        "cases",
        "runs with a collision (collisions)",
        "stalled",
        "mean cost",
        f"cost / {args.yardstick}'s",
        "iterations a step",
        "step median / p99 / max [ms]",
    ]
    print_blocks(table(head, rows))
    print(
        f"instances {', '.join(map(str, inst))}; seeds {', '.join(map(str, seeds))}"
        + (f"; default scenario seeds {dseeds[0]}-{dseeds[-1]}" if dseeds else "")
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
