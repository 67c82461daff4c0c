"""Reproduce the course report's Tables II-V (effect of T, Q, q, R) with the sweep API, beside its numbers.

The report solved a CasADi Opti problem rebuilt every step; we build the NLP once and warm-start,
so our step times are not comparable in kind, only in order of magnitude.  The report's figures are
the lab's data (lab/data/course.json); the published table is ``python -m lab results --parts course``.

    python examples/04_report_tables.py [--steps N] [--seeds N] [--workers N] [--out DIR]
"""

import argparse
import json
import os
from pathlib import Path

from mpc import Scenario
from mpc.experiments import sweep

#: the report's numbers, as the results page prints them: (Q, q, R, T) -> (average step [ms], final error)
COURSE = json.loads((Path(__file__).resolve().parents[1] / "lab" / "data" / "course.json").read_text())
REPORT = {(r["Q"], r["q"], r["R"], r["T"]): (r["avg_step_ms"], r["final_error"]) for r in COURSE["rows"]}
TABLES = {
    "II (horizon T)": {"horizon": [10, 15, 25]},
    "III (Q)": {"Q": [10, 20, 30]},
    "IV (q)": {"q": [10, 30, 80]},
    "V (R, with q = 30)": {"R": [5, 15]},
}

if __name__ == "__main__":  # worker processes re-import this file
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--steps", type=int, default=int(os.environ.get("MPC_EXAMPLE_STEPS", 240)))
    p.add_argument("--seeds", type=int, default=1, help="seeds from the scenario's (10) up; the report ran one")
    p.add_argument("--workers", type=int, default=1, help="processes; 1 keeps step times free of contention")
    p.add_argument("--out", default="out/04_report_tables")
    args = p.parse_args()
    print(
        f"{'table':<20} {'Q':>3} {'q':>3} {'R':>3} {'T':>3} | final error: {'report':>7} {'ours':>16} | "
        f"mean step [ms]: {'report':>7} {'ours':>6} | failures"
    )
    for table, grid in TABLES.items():
        base = Scenario.default().replace(steps=args.steps, cost={"q": 30} if "R" in grid else {})
        result = sweep(base, "ipopt", grid, seeds=args.seeds, workers=args.workers)
        result.write(os.path.join(args.out, table.split()[0]), plot=False)
        for v in result.variants:
            a, c = result.solvers[v.label], v.scenario.cost
            key = (int(c.Q[0][0]), int(c.q), int(c.R[0][0]), c.horizon)
            ms, err = (f"{x:.2f}" for x in REPORT[key]) if key in REPORT else ("-", "-")
            ours = f"{a['final_error']['mean']:.2f}" + (f" ± {a['final_error']['std']:.2f}" if a["runs"] > 1 else "")
            print(
                f"{table:<20} {key[0]:>3} {key[1]:>3} {key[2]:>3} {key[3]:>3} | {err:>20} {ours:>16} | "
                f"{ms:>23} {a['step_time_ms']['mean']:>6.2f} | {a['solver_failures']['total']}"
            )
