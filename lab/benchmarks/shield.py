"""The safety shield (``shield=dp``) on chosen cases: what chose its defaults, and what it costs.

``cases``: each solver unshielded and with each shield setting, paired run by run (the same seeds), on suite
instances and seeds and on the default scenario's seeds at a noise scale; per solver and setting: runs with a
collision, stalled runs, interventions per run, the cost increase over the unshielded run where that did not
collide (mean / largest), the runs without an intervention (their cost change: 0 when the run is unchanged), the
step-time overhead (timing-sensitive with --workers > 1).  The tuning cases are the defaults below; the held-out
ones are ``--instances 5,6,7 --seeds 100,101 --default-seeds 200-209``::

    python -m lab.benchmarks.shield cases --solvers osqp,baseline \\
        --settings '{}' '{"shield_eps": 0.05}' '{"shield_eps": 0.05, "shield_slack": 0.05}' --workers 2

``solve``: the policy's solve and F's, each in a fresh process (time, peak memory), and the H-step recursion's
time (docs: why the discounted fixed point).  ``overhead``: the filter alone per step of shielded runs.
"""

from __future__ import annotations

import json
import sys

from mpc.scenario import Scenario, load_scenario
from mpc.suite import FAMILIES

from ..results.core import table
from ..studies.shield import Case, decide_overhead, paired_runs, solve_costs_alone, summarize
from .common import parser, print_blocks


def seeds(text: str) -> tuple[int, ...]:
    """``1000,1001`` or ``200-209``."""
    if "-" in text and "," not in text:
        a, b = text.split("-")
        return tuple(range(int(a), int(b) + 1))
    return tuple(int(s) for s in text.split(",") if s)


def main(argv: list[str] | None = None) -> int:
    ap = parser(__doc__)
    sub = ap.add_subparsers(dest="command", required=True)
    c = sub.add_parser("cases")
    c.add_argument("--solvers", default="osqp,ipopt,baseline")
    c.add_argument("--settings", nargs="+", default=["{}"], help="shield settings as JSON objects")
    c.add_argument("--families", default="on-path,field,gate,crossing,waypoints")
    c.add_argument("--instances", default="10,11,12,13")
    c.add_argument("--seeds", default="1000,1001,1002")
    c.add_argument("--default-seeds", default="1000-1009", help="the default scenario's seeds ('' for none)")
    c.add_argument("--noise", default="1", help="the default scenario's noise scales, e.g. 1,2,3")
    c.add_argument("--workers", type=int, default=1)
    c.add_argument("--steps", type=int)
    c.add_argument("--json", help="write the records here")
    s = sub.add_parser("solve")
    s.add_argument("--horizon", type=int, default=20)
    s.add_argument("--scenario")
    o = sub.add_parser("overhead")
    o.add_argument("--solver", default="osqp")
    o.add_argument("--seeds", default="200-204")
    args = ap.parse_args(argv)
    if args.command == "solve":
        print(json.dumps(solve_costs_alone(args.scenario, args.horizon), indent=1))
        return 0
    if args.command == "overhead":
        print(json.dumps(decide_overhead(Scenario.default(), seeds(args.seeds), args.solver), indent=1))
        return 0
    cases = [
        Case(f"{f}/{i}", FAMILIES[f](int(i)), seeds(args.seeds))
        for f in args.families.split(",")
        if f
        for i in args.instances.split(",")
    ]
    if args.default_seeds:
        for scale in args.noise.split(","):
            sc = Scenario.default() if scale == "1" else load_scenario(f"noise_{scale}x")
            cases.append(Case(f"default/{scale}x", sc, seeds(args.default_seeds)))
    settings = [json.loads(t) for t in args.settings]
    records = paired_runs(cases, args.solvers.split(","), settings, workers=args.workers, steps=args.steps)
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(records, fh)
    by_family: dict[str, list] = {}
    for r in records:
        by_family.setdefault(r["case"].split("/")[0], []).append(r)
    head = [
        "solver",
        "setting",
        "runs",
        "collided",
        "stalled",
        "interventions/run",
        "cost +% mean",
        "cost +% max",
        "untouched (same run)",
        "step +ms",
    ]
    blocks = []
    for name, recs in [("all", records), *sorted(by_family.items())]:
        rows = [
            [
                r["solver"],
                r["setting"],
                r["runs"],
                r["runs_with_collision"],
                r["stalled"],
                f"{r['interventions_per_run']:.1f}",
                f"{100 * r['cost_increase_mean']:.2f}",
                f"{100 * r['cost_increase_max']:.1f}",
                f"{r['untouched']} ({r['untouched_same_run']})",
                f"{r['step_overhead_ms']:.3f}",
            ]
            for r in summarize(recs)
        ]
        blocks.append(f"**{name}**\n\n" + table(head, rows))
    print_blocks(*blocks)
    return 0


if __name__ == "__main__":
    sys.exit(main())
