"""One case of the scenario suite: draw a family's instance, check it, run solver variants on it.

python examples/09_suite_instance.py [--family on-path] [--instance 1] [--solvers "osqp,osqp[candidates=true]"]
    [--seeds 0,1] [--steps N]

A solver may be a variant with options in brackets, labelled by its text (``ipopt[terminal=gpi]``).
``python -m lab.benchmarks.suite_cases`` (from a checkout) runs variants over many instances and seeds (the
tuning and held-out cases).
"""

import argparse
import os

from mpc import make_controller, simulate
from mpc.experiments import solver_specs
from mpc.suite import FAMILIES, violations

p = argparse.ArgumentParser(description=__doc__)
p.add_argument("--family", default="on-path", choices=sorted(FAMILIES))
p.add_argument("--instance", type=int, default=1)
p.add_argument("--solvers", default="osqp,osqp[candidates=true],ipopt")
p.add_argument("--seeds", default="0")
p.add_argument("--steps", type=int, default=int(os.environ.get("MPC_EXAMPLE_STEPS", 0)) or None)
args = p.parse_args()

family = FAMILIES[args.family]
scenario = family(args.instance)  # deterministic in the instance number
print(f"{scenario.name}: {family.summary}; {len(scenario.obstacles)} disc(s), {scenario.steps} steps")
print("validity rules broken:", violations(scenario) or "none")
if args.steps:
    scenario = scenario.replace(steps=args.steps)
for spec in solver_specs(args.solvers):  # label, registered solver, its options
    controller = make_controller(spec.solver, scenario, **dict(spec.options))
    for seed in map(int, args.seeds.split(",")):
        s = simulate(scenario, controller, seed=seed).summary()
        print(
            f"  {spec.label:24s} seed {seed}: cost {s['closed_loop_cost']:8.1f}  collisions {s['collisions']:3d}  "
            f"min clearance {s['min_clearance']:+.3f} m  step median {s['step_time_ms']['median']:.2f} ms"
        )
