"""Step time against horizon: the convex CEC (OSQP, qpsolvers backends) against IPOPT and fatrop.

The ``horizon`` part of ``mpc-track results`` with this script's flags (mpc.results.horizon): for
each horizon T the default scenario (one seed) is run once to warm up, then once timed; prints the
median / p95 step (ms) per solver and horizon, the closed-loop costs, and optionally the plain
references: ``--fatrop-reference`` (a textbook fatrop OCP replayed on the states the project's
fatrop visited) and ``--rti-reference`` (a hand-written RTI of the same QP in closed loop beside
``osqp[risk=none]`` and ``osqp``, 3 repetitions alternating, T = 10).

    python -m lab.benchmarks.qp --plot scaling.png
    python -m lab.benchmarks.qp --horizons 10 --solvers osqp,ipopt,osqp-sqp
    python -m lab.benchmarks.qp --horizons 10 --solvers fatrop --fatrop-reference
    python -m lab.benchmarks.qp --rti-reference --references-only
"""

from __future__ import annotations

import sys
from pathlib import Path

from ..parts import horizon as tables
from ..studies import horizon as h
from .common import add_steps, parser, print_blocks, solver_list


def main(argv: list[str] | None = None) -> int:
    ap = parser(__doc__)
    ap.add_argument("--horizons", type=int, nargs="+", default=list(h.HORIZONS))
    ap.add_argument("--solvers", help="comma-separated (default: osqp, ipopt, fatrop and the installed backends)")
    add_steps(ap, 240)
    ap.add_argument("--seed", type=int, default=10)
    ap.add_argument("--fatrop-reference", action="store_true", help="also the plain fatrop OCP against fatrop")
    ap.add_argument("--rti-reference", action="store_true", help="also the plain RTI against osqp (T = 10)")
    ap.add_argument("--references-only", action="store_true", help="skip the solvers' sweep")
    ap.add_argument("--plot", help="save the log-log plot of median step time against T here")
    args = ap.parse_args(argv)
    if not args.references_only:
        solvers = solver_list(args.solvers) if args.solvers else h.horizon_solvers()
        results = h.sweep_horizons(solvers, args.horizons, args.steps, args.seed)
        print_blocks(tables.time_table(results), tables.cost_table(results), tables.reading(results))
        if args.plot:
            print(f"plot: {h.scaling_figure(results, args.seed, Path(args.plot))}")
    if args.fatrop_reference:
        rows = h.fatrop_rows(args.horizons, args.steps, args.seed)
        print_blocks(tables.fatrop_table(rows), tables.fatrop_reading(rows))
    if args.rti_reference:
        rti = h.rti_reference(args.steps, args.seed)
        print_blocks(tables.rti_table(rti), tables.rti_reading(rti))
    return 0


if __name__ == "__main__":
    sys.exit(main())
