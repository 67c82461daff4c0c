"""GPI against IPOPT on any scenario: cost, RMS, collisions, steps to reach the path, off-grid steps.

The ``gpi-scenarios`` part's row for one scenario: every solver on the same seeds (GPI's policy
solved, or reused from the cache, for the scenario); mean closed-loop cost and RMS position error,
collisions (and runs with one), the largest number of steps until the position error is first
below 0.3 m, and the first solver's RMS and cost over the last's.  GPI options go in a variant:
``--solvers "gpi[preset=compact],ipopt"``.

    python -m lab.benchmarks.gpi_scenarios [--scenario FILE] [--seed 0] [--seeds 20] [--solvers gpi,ipopt]
"""

from __future__ import annotations

import sys

from mpc.scenario import load_scenario

from ..parts.gpi_scenarios import SOLVERS, gpi_scenarios_table, scenario_runs
from .common import add_steps, parser, print_blocks, solver_list


def main(argv: list[str] | None = None) -> int:
    ap = parser(__doc__)
    ap.add_argument("--scenario", help="scenario TOML (default: the default scenario)")
    ap.add_argument("--seed", type=int, default=0, help="first seed (default: %(default)s)")
    ap.add_argument("--seeds", type=int, default=20, help="number of seeds (default: %(default)s)")
    ap.add_argument("--solvers", default=",".join(SOLVERS), help="comma-separated; ratios to the last")
    ap.add_argument("--workers", type=int, default=1)
    add_steps(ap)
    args = ap.parse_args(argv)
    sc = load_scenario(args.scenario)
    if args.steps:
        sc = sc.replace(steps=args.steps)
    solvers = solver_list(args.solvers)
    seeds = list(range(args.seed, args.seed + args.seeds))
    rows = {args.scenario or "default": {"seeds": seeds, "solvers": scenario_runs(sc, solvers, seeds, args.workers)}}
    print_blocks(*gpi_scenarios_table(rows, solvers))
    return 0


if __name__ == "__main__":
    sys.exit(main())
