"""Solve the convex CEC's QP with another backend through qpsolvers (e.g. clarabel, daqp, piqp).

python examples/05_qpsolvers_backend.py [--steps N] [--backend NAME]
"""

import argparse
import os
import sys

from mpc import Scenario, make_controller, simulate
from mpc.experiments import buildable
from mpc.registry import entries

p = argparse.ArgumentParser(description=__doc__)
p.add_argument("--steps", type=int, default=int(os.environ.get("MPC_EXAMPLE_STEPS", 240)))
p.add_argument("--out", help="unused; accepted for a uniform interface")
p.add_argument("--backend", help="a qpsolvers backend (default: the first of daqp, clarabel, piqp, osqp installed)")
args = p.parse_args()

family = {e.name.split(":", 1)[1]: e for e in entries() if e.name.startswith("qpsolvers:") and buildable(e)}
if not family:
    print("no qpsolvers backend is available here (needs qpsolvers and mpc.controllers.qp); skipping")
    sys.exit(0)
backend = args.backend or next((b for b in ("daqp", "clarabel", "piqp", "osqp") if b in family), sorted(family)[0])
print(f"qpsolvers backends found: {', '.join(sorted(family))}; using {backend}")

scenario = Scenario.default().replace(steps=args.steps)
for name in (f"qpsolvers:{backend}", "osqp"):  # the same QP: direct OSQP interface for reference
    result = simulate(scenario, make_controller(name, scenario), seed=10)
    s = result.summary()
    print(
        f"{name:>20}: final_error {s['final_error']:.2f}, cost {s['closed_loop_cost']:.1f}, "
        f"failures {s['solver_failures']}, step median {s['step_time_ms']['median']:.3f} ms"
    )
