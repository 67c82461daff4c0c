"""Deadline mode on the default scenario: does every step return within the deadline plus the overhead?

The ``deadline`` part's row for one solver: a fresh controller per seed, ``simulate(...,
max_step_ms=D)``; prints the wall-clock step's median / p99 / max, the steps over ``D + 0.5 ms``
(the stated overhead) and the largest of them, the steps the deadline cut, the collisions and
the mean closed-loop cost.  ``--max-step-ms none`` runs without a deadline and counts the steps
over 5 ms instead.  Wall time: run it on a quiet machine.

    python -m lab.benchmarks.deadline --solver osqp --max-step-ms 1
    python -m lab.benchmarks.deadline --solver ipopt --max-step-ms 3 --seed0 10 --seeds 20
    python -m lab.benchmarks.deadline --solver osqp --max-step-ms none
"""

from __future__ import annotations

import sys

from mpc import Scenario

from ..parts.deadline import deadline_row, deadline_table
from .common import add_seeds, add_steps, parser, print_blocks


def main(argv: list[str] | None = None) -> int:
    ap = parser(__doc__)
    ap.add_argument("--solver", default="osqp")
    ap.add_argument("--max-step-ms", type=lambda v: None if v == "none" else float(v), default=1.0)
    add_seeds(ap, 20, 10, "--seed0")
    add_steps(ap)
    args = ap.parse_args(argv)
    sc = Scenario.default() if args.steps is None else Scenario.default().replace(steps=args.steps)
    row = deadline_row(args.solver, args.max_step_ms, range(args.seed0, args.seed0 + args.seeds), sc)
    print_blocks(deadline_table([row]))
    return 0


if __name__ == "__main__":
    sys.exit(main())
