"""Chance constraints (``risk``) against the margin floor, at 1x-3x the noise.

    python examples/08_risk_study.py [--solver osqp] [--seeds 30] [--seed0 1000] [--rule max]

For each noise level, margin floor and risk (``none``: today's fixed margin, the floor):
collisions summed over the seeds, runs with a collision, the worst clearance and the mean
closed-loop cost (the same seeds, hence the same noise sequences, in every cell).
"""

import argparse
import os

import numpy as np

from mpc import Scenario, make_controller, simulate

parser = argparse.ArgumentParser()
parser.add_argument("--solver", default="osqp")
parser.add_argument("--seeds", type=int, default=30)
parser.add_argument("--seed0", type=int, default=1000)
parser.add_argument("--risks", default="none,0.02,0.01,0.005,0.002,0.001,0.0005")
parser.add_argument("--floors", default="0.05,0.1,0.15")
parser.add_argument("--noise", default="1,2,3")
parser.add_argument("--rule", default="max", help="margin_rule: max or sum")
parser.add_argument("--steps", type=int, default=int(os.environ.get("MPC_EXAMPLE_STEPS", 0)) or None)
args = parser.parse_args()

base = Scenario.default() if not args.steps else Scenario.default().replace(steps=args.steps)
seeds = range(args.seed0, args.seed0 + args.seeds)
print(f"{args.solver}, margin_rule {args.rule}, seeds {seeds.start}-{seeds.stop - 1}")
print("| noise | floor | risk | collisions | runs with a collision | worst clearance (m) | mean cost |")
print("|---|---|---|---|---|---|---|")
for scale in map(float, args.noise.split(",")):
    for floor in map(float, args.floors.split(",")):
        sc = base.replace(safety_margin=floor, noise={"std": tuple(scale * s for s in base.noise.std)})
        for risk in args.risks.split(","):
            ctl = make_controller(args.solver, sc, risk=None if risk == "none" else float(risk), margin_rule=args.rule)
            runs = [simulate(sc, ctl, seed=seed).metrics for seed in seeds]
            hits = [m["collisions"] for m in runs]
            print(
                f"| {scale:g}x | {floor:.2f} | {risk} | {sum(hits)} | {sum(h > 0 for h in hits)} | "
                f"{min(m['min_clearance'] for m in runs):+.3f} | "
                f"{np.mean([m['closed_loop_cost'] for m in runs]):.1f} |",
                flush=True,
            )
