"""How the obstacle safety margin trades clearance against tracking cost, at 1x-3x the noise.

    python examples/07_margin_study.py [--seeds 20] [--solver fatrop] [--risk none]

For each margin and noise level: collisions summed over the seeds, the worst
clearance of any run, and the mean closed-loop cost (the same seeds, hence the
same noise sequences, in every cell).  The fixed margin alone by default (``--risk none``):
with the chance constraints on (``--risk 0.005``, the controllers' default) the margin is
their floor, ``max(margin, kappa sigma)``.
"""

import argparse
import os

import numpy as np

from mpc import Scenario, make_controller, simulate

parser = argparse.ArgumentParser()
parser.add_argument("--seeds", type=int, default=20)
parser.add_argument("--solver", default="fatrop")
parser.add_argument("--margins", default="0,0.05,0.1,0.15,0.2,0.25")
parser.add_argument("--noise", default="1,2,3")
parser.add_argument("--risk", default="none", help="the chance constraints' risk, or none (the fixed margin alone)")
parser.add_argument("--steps", type=int, default=int(os.environ.get("MPC_EXAMPLE_STEPS", 0)) or None)
args = parser.parse_args()

base = Scenario.default()
if args.steps:
    base = base.replace(steps=args.steps)
print(f"{args.solver}, {args.seeds} seeds per cell")
print("| noise | margin | collisions | runs with a collision | worst clearance (m) | mean cost | mean RMS (m) |")
print("|---|---|---|---|---|---|---|")
for scale in map(float, args.noise.split(",")):
    for margin in map(float, args.margins.split(",")):
        sc = base.replace(safety_margin=margin, noise={"std": tuple(scale * s for s in base.noise.std)})
        ctl = make_controller(args.solver, sc, risk=None if args.risk == "none" else float(args.risk))
        runs = [simulate(sc, ctl, seed=seed).metrics for seed in range(args.seeds)]
        hits = [m["collisions"] for m in runs]
        print(
            f"| {scale:g}x | {margin:.2f} | {sum(hits)} | {sum(h > 0 for h in hits)} | "
            f"{min(m['min_clearance'] for m in runs):+.3f} | {np.mean([m['closed_loop_cost'] for m in runs]):.1f} | "
            f"{np.mean([m['rms_position_error'] for m in runs]):.4f} |",
            flush=True,
        )
