"""The moving-world study on any named set of seeds, settings and solvers (:mod:`lab.studies.crowd`)::

python -m lab.benchmarks.crowd --cases tuning --solvers "osqp-gpi[shield=dp,shield_agent_eps=0.05]" --workers 2
python -m lab.benchmarks.crowd --cases report --workers 2
python -m lab.benchmarks.crowd --calibration --cases held-out
"""

from __future__ import annotations

import sys
from collections.abc import Sequence

from mpc.experiments import split_top

from ..results.core import table
from ..studies.crowd import CASES, SETTINGS, SOLVERS, calibration, protocol, protocol_table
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
    args = ap.parse_args(argv)
    seeds = CASES[args.cases]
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
