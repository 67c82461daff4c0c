"""A disc centred on the path traps a local MPC; two answers side by side: candidate plans (one per side of
the disc) and the GPI value as the MPC's terminal cost, against the plain MPC and GPI alone.

    python examples/10_two_answers_to_a_trap.py [--solver ipopt|osqp] [--seeds 3] [--steps N]

``python -m lab.benchmarks.trap_layouts`` runs the same answers on more layouts; ``python -m lab results
--parts traps`` on the suite's trap families (both from a checkout).
"""

import argparse
import os

from mpc import load_scenario, make_controller, simulate

p = argparse.ArgumentParser(description=__doc__)
p.add_argument("--solver", default="ipopt", choices=("ipopt", "fatrop", "osqp"))
p.add_argument("--seeds", type=int, default=3)
p.add_argument("--steps", type=int, default=int(os.environ.get("MPC_EXAMPLE_STEPS", 0)) or None)
args = p.parse_args()

scenario = load_scenario("circle_trap")  # a bundled scenario (mpc-track scenario --list)
if args.steps:
    scenario = scenario.replace(steps=args.steps)
variants = {  # label: (registered solver, its options)
    f"{args.solver}, plain": (args.solver, {"candidates": False}),
    f"{args.solver}, candidate plans": (args.solver, {"candidates": True}),
    f"{args.solver}, GPI terminal value": (args.solver, {"candidates": False, "terminal": "gpi"}),
    "gpi alone": ("gpi", {}),
}
for label, (name, options) in variants.items():
    controller = make_controller(name, scenario, **options)  # built once, reused over the seeds
    runs = [simulate(scenario, controller, seed=seed).summary() for seed in range(args.seeds)]
    cost = sum(r["closed_loop_cost"] for r in runs) / len(runs)
    print(
        f"  {label:32s} mean cost {cost:8.1f}  collisions {sum(r['collisions'] for r in runs):3d}  "
        f"step median {sorted(r['step_time_ms']['median'] for r in runs)[len(runs) // 2]:.2f} ms"
    )
