"""The GPI policy at scale, one study at a time (:mod:`lab.studies.dp_scale`; every solve in a fresh process)::

python -m lab.benchmarks.dp_scale squares [--steps 240] [--scales 1,4,10,16.667]
python -m lab.benchmarks.dp_scale stages [--stages 100,400,2000]
python -m lab.benchmarks.dp_scale warehouse           # the policy and the shield's F
python -m lab.benchmarks.dp_scale runs [--seeds 5]    # osqp-gpi (and shielded) on the tour
python -m lab.benchmarks.dp_scale default --ref DIR [--pairs 3]   # against another checkout
"""

from __future__ import annotations

import json
import sys
from typing import Any

from ..studies.dp_scale import SCALES, STAGES, closed_loop, default_against, squares, stages, warehouse_tables
from .common import parser


def main(argv: list[str] | None = None) -> int:
    ap = parser(__doc__)
    ap.add_argument("what", choices=("squares", "stages", "warehouse", "runs", "default"))
    ap.add_argument("--steps", type=int, default=None, help="squares: steps (240); warehouse/runs: cut the tour")
    ap.add_argument("--scales", default=",".join(f"{s:g}" for s in SCALES))
    ap.add_argument("--stages", default=",".join(map(str, STAGES)))
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--ref", help="default: the other checkout's root (its code on PYTHONPATH)")
    ap.add_argument("--pairs", type=int, default=3)
    args = ap.parse_args(argv)
    if args.what == "squares":
        res: Any = squares([float(s) for s in args.scales.split(",")], args.steps or 240)
    elif args.what == "stages":
        res = stages([int(n) for n in args.stages.split(",")])
    elif args.what == "warehouse":
        res = warehouse_tables(args.steps)
    elif args.what == "runs":
        res = closed_loop(seeds=range(args.seeds), steps=args.steps)
    else:
        if not args.ref:
            ap.error("default needs --ref DIR (e.g. a worktree of the previous commit)")
        res = default_against(args.ref, args.pairs)
    print(json.dumps(res, indent=1, default=float))
    return 0


if __name__ == "__main__":
    sys.exit(main())
