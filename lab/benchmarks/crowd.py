"""The moving-world study on any named set of seeds, settings and solvers (:mod:`lab.studies.crowd`)::

python -m lab.benchmarks.crowd --cases tuning --solvers "osqp-gpi[shield=dp,shield_agent_eps=0.05]" --workers 2
python -m lab.benchmarks.crowd --cases report --workers 2
python -m lab.benchmarks.crowd --calibration --cases held-out
python -m lab.benchmarks.crowd --timing --cases tuning --solvers osqp-gpi,ipopt

``--timing``: the step time against the number of pedestrians (blind crowds of 0 / 4 / 8 / 12, every solver in one
process, side by side) on the cases' seeds.
"""

from __future__ import annotations

import sys
from collections.abc import Sequence

from mpc.experiments import split_top

from ..results.core import table
from ..studies.crowd import CASES, SETTINGS, SOLVERS, TIMING_COUNTS, calibration, protocol, protocol_table, timing
from .common import parser


def main(argv: Sequence[str] | None = None) -> int:
    ap = parser(__doc__)
    ap.add_argument("--cases", choices=sorted(CASES), default="tuning", help="the named set of seeds")
    ap.add_argument("--settings", default=",".join(map(str, SETTINGS)), help="crowd instances (0-2 reactive 4/8/12, "
                    "3-5 blind 4/8/12)")  # fmt: skip
    ap.add_argument("--solvers", default=",".join(SOLVERS), help="solvers or variants, comma-separated")
    ap.add_argument("--steps", type=int, help="shorten every run")
    ap.add_argument("--workers", type=int, default=1)
    ap.add_argument("--calibration", action="store_true", help="the cv predictor's check on the cases' seeds instead")
    ap.add_argument("--timing", action="store_true", help="the step time against the number of pedestrians instead")
    args = ap.parse_args(argv)
    seeds = CASES[args.cases]
    if args.timing:
        tm = timing(split_top(args.solvers), seeds, args.steps)
        first, last = str(TIMING_COUNTS[0]), str(TIMING_COUNTS[-1])
        rows = [[s, *(f"{v[str(n)]['median']:.3f} / {v[str(n)]['p99']:.3f}" for n in TIMING_COUNTS),
                 f"{v[last]['median'] / v[first]['median']:.2f}x"] for s, v in tm.items()]  # fmt: skip
        head = ["solver", *(f"{n} pedestrians: median / p99 [ms]" for n in TIMING_COUNTS), f"median, {last} / {first}"]
        print(table(head, rows))
        return 0
    if args.calibration:
        c = calibration(seeds)
        rows = [[t, *(f"{v[k]:.3f}" for k in ("p90_m", "rms_axis_m", "predicted_std_m", "inside_1sigma",
                                              "inside_2sigma"))] for t, v in c["taus"].items()]  # fmt: skip
        print(table(["tau [s]", "p90 [m]", "RMS/axis [m]", "s [m]", "within s", "within 2 s"], rows))
        return 0
    settings = [int(i) for i in args.settings.split(",")]
    solvers = split_top(args.solvers)
    t = protocol_table(protocol(settings, seeds, solvers, args.steps, args.workers))
    head = ["solver", *(f"inst {i}: moving/run · cost/free · static" for i in settings)]
    rows = [
        [s, *(f"{t[str(i)][s]['moving_contacts_per_run']:.2f} · {t[str(i)][s].get('cost_vs_agent_free', 0):.2f} · "
              f"{t[str(i)][s]['runs_with_static_collision']}" for i in settings)]
        for s in solvers
    ]  # fmt: skip
    print(table(head, rows))
    return 0


if __name__ == "__main__":
    sys.exit(main())
