"""The guided refiners against GPI on any named set of cases, and the check's step time
(:mod:`lab.studies.refiner`)::

python -m lab.benchmarks.refiner --sets third --workers 2
python -m lab.benchmarks.refiner --sets held-out --families held,waypoints --workers 2
python -m lab.benchmarks.refiner --cases held_corner --seeds 40-49 \\
    --variants "gpi,osqp-gpi,osqp-gpi[guide_check=false]"
python -m lab.benchmarks.refiner --timing [--cases default:0,on-path:0 --seeds 0-1] [--variants osqp-gpi]

Costs: per family and variant, the mean cost over the first variant's (the yardstick, ``gpi``) on the same cases
and seeds, the largest run's ratio, colliding runs (steps) and the share of the steps the check applied the
guide's control.  ``--timing``: each guided preset of ``--variants`` with and without the check, side by side in
one process (the default cases: the default scenario and the first instance of each trap family, seeds 0-1).
"""

from __future__ import annotations

import sys
from collections.abc import Sequence

from ..results.core import table
from ..studies.refiner import (
    FAMILIES,
    GUIDED,
    SETS,
    SUMMARY_HEAD,
    TIMING_CASES,
    TIMING_SEEDS,
    VARIANTS,
    run_cases,
    set_cases,
    step_times,
    summarize,
    summary_rows,
    timing_reading,
    timing_table,
)
from .common import parser, print_blocks, solver_list


def _seeds(text: str) -> tuple[int, ...]:
    """``40-49`` or ``0,3,5``."""
    if "-" in text:
        a, b = (int(v) for v in text.split("-"))
        return tuple(range(a, b + 1))
    return tuple(int(v) for v in text.split(","))


def main(argv: Sequence[str] | None = None) -> int:
    ap = parser(__doc__)
    ap.add_argument("--sets", choices=sorted(SETS), help="a named set of instances and seeds")
    ap.add_argument("--families", default=",".join(FAMILIES), help="the families of --sets")
    ap.add_argument("--cases", help="comma-separated FAMILY:INSTANCE or scenario files (with --seeds)")
    ap.add_argument("--seeds", help="seeds of --cases: A-B or a comma-separated list")
    ap.add_argument("--variants", help=f"comma-separated, the first the yardstick (default {','.join(VARIANTS)}; "
                    f"--timing: the presets, default {','.join(GUIDED)})")  # fmt: skip
    ap.add_argument("--timing", action="store_true", help="the step time with and without the check")
    ap.add_argument("--steps", type=int, help="shorten every run")
    ap.add_argument("--workers", type=int, default=1, help="local processes (costs do not depend on them)")
    a = ap.parse_args(argv)
    if a.timing:
        cases = a.cases.split(",") if a.cases else list(TIMING_CASES)
        seeds = _seeds(a.seeds) if a.seeds else TIMING_SEEDS
        rows = step_times(cases, seeds, solver_list(a.variants) if a.variants else GUIDED, a.steps)
        print_blocks(timing_table(rows), timing_reading(rows))
        return 0
    variants = solver_list(a.variants) if a.variants else list(VARIANTS)
    if a.sets:
        cases, seeds = set_cases(a.sets, a.families.split(","))
    elif a.cases and a.seeds:
        cases, seeds = a.cases.split(","), _seeds(a.seeds)
    else:
        ap.error("give --sets, or --cases with --seeds (or --timing)")
    rows = run_cases(cases, seeds, variants, a.workers, a.steps)
    print_blocks(table(SUMMARY_HEAD, summary_rows(summarize(rows, variants))))
    return 0


if __name__ == "__main__":
    sys.exit(main())
