"""The Gymnasium study on any named set of cases, agents and wrapper settings (:mod:`lab.studies.gym`)::

python -m lab.benchmarks.gym --cases tuning --settings '{}' '{"eps": 0.0005}' --workers 2
python -m lab.benchmarks.gym --cases report --workers 2
"""

from __future__ import annotations

import json
import sys
from collections.abc import Sequence

from ..results.core import table
from ..studies.gym import AGENTS, CASES, SUMMARY_HEAD, TRAPS, run_cases, summarize, summary_reading, summary_rows
from .common import parser


def main(argv: Sequence[str] | None = None) -> int:
    ap = parser(__doc__)
    ap.add_argument("--cases", choices=sorted(CASES), default="report", help="the named set of cases")
    ap.add_argument("--families", default=",".join(TRAPS), help="comma-separated suite families")
    ap.add_argument("--agents", default=",".join(AGENTS), help="'random' and registered controllers")
    ap.add_argument("--settings", nargs="*", default=["{}"], help="wrapper settings as JSON (e.g. '{\"eps\": 0.001}')")
    ap.add_argument("--steps", type=int, help="shorten every run")
    ap.add_argument("--workers", type=int, default=1)
    args = ap.parse_args(argv)
    settings = [json.loads(s) for s in args.settings]
    instances, seeds = CASES[args.cases]
    records = run_cases(
        args.families.split(","), instances, seeds, settings, args.agents.split(","), args.steps, args.workers
    )
    summary = summarize(records)
    print(table(SUMMARY_HEAD, summary_rows(summary)))
    print()
    print(summary_reading(summary))
    for r in summary:
        if r.get("colliding_cases"):
            print(f"{r['agent']} + {r['setting']}: collided on {', '.join(r['colliding_cases'])}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
