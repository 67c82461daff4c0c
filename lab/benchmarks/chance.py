"""Step-time overhead of the chance constraints: each CEC's median step with them (the default) over without.

The ``chance`` part's first table with this script's flags: per solver, two controllers on the
default scenario, ``risk=none`` (the fixed margin) and the default (chance constraints on), run
seed by seed in turn in one process, so both see the same machine load; the ratio of the two
runs' median steps per seed, and its median over the seeds.  Read the ratios, not the times.

    python -m lab.benchmarks.chance
    python -m lab.benchmarks.chance --solvers osqp,ipopt --seeds 8
"""

from __future__ import annotations

import sys

from mpc import Scenario

from ..parts.chance import SEEDS, SOLVERS, chance_overhead, chance_table
from .common import add_seeds, add_steps, parser, print_blocks, solver_list


def main(argv: list[str] | None = None) -> int:
    ap = parser(__doc__)
    ap.add_argument("--solvers", default=",".join(SOLVERS), help="comma-separated CECs")
    add_seeds(ap, SEEDS[1], SEEDS[0])
    add_steps(ap)
    args = ap.parse_args(argv)
    sc = Scenario.default() if args.steps is None else Scenario.default().replace(steps=args.steps)
    seeds = range(args.first_seed, args.first_seed + args.seeds)
    rows = {s: chance_overhead(s, sc, seeds) for s in solver_list(args.solvers)}
    print_blocks(*chance_table(rows))
    return 0


if __name__ == "__main__":
    sys.exit(main())
