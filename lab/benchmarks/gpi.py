"""Benchmark: our structured GPI solver against QuantEcon's DiscreteDP on the same MDP, in one process.

The ``gpi`` part's solve benchmark (dp.results) with this script's flags: the course preset's MDP
(100 x 9 x 9 x 9 states, 10 x 10 controls) solved by our VI, GPI and PI, then exported row by row
(``GridMDP.to_sparse``, QuantEcon's state-action form) and solved by ``quantecon.markov.DiscreteDP``
with the same accuracy of V (``epsilon = 2 tol``), when quantecon is installed.

    python -m lab.benchmarks.gpi                 # course preset, ours and QuantEcon (MPI, VI)
    python -m lab.benchmarks.gpi --qe-pi         # also QuantEcon's policy iteration (minutes)
    python -m lab.benchmarks.gpi --default       # also the default preset, periodic and finite horizon
    python -m lab.benchmarks.gpi --quick         # a small grid in place of the course preset
"""

from __future__ import annotations

import sys

from dp.grid import GridSpec, preset

from ..parts import gpi as part
from ..studies import gpi as r
from .common import parser, print_blocks


def main(argv: list[str] | None = None) -> int:
    ap = parser(__doc__)
    ap.add_argument("--tol", type=float, default=r.TOL)
    ap.add_argument("--gamma", type=float, default=r.COURSE_GAMMA)
    ap.add_argument("--repeat", type=int, default=3, help="best of N for our solves")
    ap.add_argument("--no-qe", action="store_true", help="skip QuantEcon")
    ap.add_argument("--qe-pi", action="store_true", help="also QuantEcon's policy iteration (slow)")
    ap.add_argument("--default", action="store_true", help="also the default preset (periodic and finite horizon)")
    ap.add_argument("--quick", action="store_true", help="a small grid in place of the course preset")
    args = ap.parse_args(argv)
    grid = GridSpec(**r.QUICK_GRID) if args.quick else preset("course")
    methods = [*r.QE_METHODS, *([("policy_iteration", "QuantEcon PI")] if args.qe_pi else [])]
    course = r.course_benchmark(grid, args.gamma, args.tol, args.repeat, qe=not args.no_qe, qe_methods=methods)
    label = "a small grid" if args.quick else "course preset"
    if not args.default:
        o = course["ours"]
        print(f"{label}: {course['states']:,} states x {course['controls']} controls, build {course['build_s']:.2f} s")
        for m, v in o.items():
            sweeps = f"{v['sweeps']} sweeps (+{v['eval_sweeps']} eval)"
            print(f"  ours {m}: {v['time_s']:.3f} s, {sweeps}, bound {v['bound']:.2g}")
        for m, v in course["qe"].items():
            slower = f"{v['iterations']} iterations ({v['slower']:.0f}x ours)"
            print(f"  {m}: {v['time_s']:.2f} s, {slower}, max |V diff| {v['max_diff']:.2g}")
        if course["qe_note"]:
            print(f"  {course['qe_note']}")
        return 0
    default = {**r.default_benchmark(args.tol), "peak_mb": r.peak_memory_alone()}
    steps = r.FINITE_STEPS if not args.quick else 30
    finite = {**r.finite_benchmark(steps), "stages": steps}
    print_blocks(part.solve_table(course, default, finite, label))
    return 0


if __name__ == "__main__":
    sys.exit(main())
