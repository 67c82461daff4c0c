"""One case of the scenario suite: draw a family's instance, check it, run two controllers on it.

python examples/09_suite_instance.py [--family on-path] [--instance 1] [--solvers osqp,ipopt] [--steps N]
"""

import argparse
import os

from mpc import make_controller, simulate
from mpc.suite import FAMILIES, violations

p = argparse.ArgumentParser(description=__doc__)
p.add_argument("--family", default="on-path", choices=sorted(FAMILIES))
p.add_argument("--instance", type=int, default=1)
p.add_argument("--solvers", default="osqp,ipopt")
p.add_argument("--steps", type=int, default=int(os.environ.get("MPC_EXAMPLE_STEPS", 0)) or None)
args = p.parse_args()

family = FAMILIES[args.family]
scenario = family(args.instance)  # deterministic in the instance number
print(f"{scenario.name}: {family.summary}; {len(scenario.obstacles)} disc(s), {scenario.steps} steps")
print("validity rules broken:", violations(scenario) or "none")
if args.steps:
    scenario = scenario.replace(steps=args.steps)
for name in args.solvers.split(","):
    s = simulate(scenario, make_controller(name, scenario), seed=0).summary()
    print(
        f"  {name:8s} cost {s['closed_loop_cost']:8.1f}  collisions {s['collisions']:3d}  "
        f"min clearance {s['min_clearance']:+.3f} m  step median {s['step_time_ms']['median']:.2f} ms"
    )
