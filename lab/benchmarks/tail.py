"""Step-time tails per solver and suite family: median, p99 and maximum of the control step.

The ``tails`` part of ``mpc-track results`` with this script's flags: each solver runs the suite's
cases (``run_suite``: one instance and seed 0 per family by default), every step's time pooled per
solver and family (the controller call alone; step 0's start-up solve is done before the loop).
Prints median / p99 / max (ms) and collisions per family and solver, then the pooled row ``all``;
``n/a`` where a solver does not apply.  Wall clock in one process: compare within one table.

    python -m lab.benchmarks.tail
    python -m lab.benchmarks.tail --solvers "osqp[step_qps=4,step_iters=600]"
    python -m lab.benchmarks.tail --solvers ipopt --families default,on-path --max-step-ms 3
"""

from __future__ import annotations

import sys

from mpc.suite.runner import run_suite

from ..parts.tails import SOLVERS, tail_reading, tail_stats, tail_table
from .common import add_steps, parser, print_blocks, solver_list


def main(argv: list[str] | None = None) -> int:
    ap = parser(__doc__)
    ap.add_argument("--solvers", default=",".join(SOLVERS), help="names or variants, comma-separated")
    ap.add_argument("--families", default="all", help="suite families, comma-separated, or all")
    ap.add_argument("--instances", type=int, default=1)
    ap.add_argument("--seeds", type=int, default=1)
    ap.add_argument("--first-seed", type=int, default=0)
    add_steps(ap)
    ap.add_argument("--max-step-ms", type=float, help="each step's deadline (as run --max-step-ms)")
    args = ap.parse_args(argv)
    solvers = solver_list(args.solvers)
    result = run_suite(
        solvers,
        args.families,
        instances=args.instances,
        seeds=args.seeds,
        first_seed=args.first_seed,
        steps=args.steps,
        max_step_ms=args.max_step_ms,
    )
    stats = tail_stats(result)
    print_blocks(tail_table(result.families, solvers, stats), tail_reading(result.families, solvers, stats))
    return 0


if __name__ == "__main__":
    sys.exit(main())
