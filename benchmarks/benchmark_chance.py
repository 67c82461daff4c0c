"""Step-time overhead of the chance constraints: each CEC's median step with them (the default) over without.

The ``chance`` part's first table with this script's flags: per solver, two controllers on the
default scenario, ``risk=none`` (the fixed margin) and the default (chance constraints on), run
seed by seed in turn in one process, so both see the same machine load; the ratio of the two
runs' median steps per seed, and its median over the seeds.  Read the ratios, not the times.

    python benchmarks/benchmark_chance.py
    python benchmarks/benchmark_chance.py --solvers osqp,ipopt --seeds 8
"""

from __future__ import annotations

import sys

from _common import add_seeds, add_steps, parser, print_blocks, solver_list

from mpc import Scenario
from mpc.results.core_parts import CHANCE_SEEDS, CHANCE_SOLVERS, chance_overhead, chance_table


def main(argv: list[str] | None = None) -> int:
    ap = parser(__doc__)
    ap.add_argument("--solvers", default=",".join(CHANCE_SOLVERS), help="comma-separated CECs")
    add_seeds(ap, CHANCE_SEEDS[1], CHANCE_SEEDS[0])
    add_steps(ap)
    args = ap.parse_args(argv)
    sc = Scenario.default() if args.steps is None else Scenario.default().replace(steps=args.steps)
    seeds = range(args.first_seed, args.first_seed + args.seeds)
    rows = {s: chance_overhead(s, sc, seeds) for s in solver_list(args.solvers)}
    print_blocks(*chance_table(rows))
    return 0


if __name__ == "__main__":
    sys.exit(main())
