"""The safety margin and the chance constraints (risk): clearance against tracking cost at 1x-3x the noise.

    python examples/07_margins_and_risk.py [--solver fatrop] [--margins 0.1,0.15] [--risks none,0.005]
        [--noise 1,2] [--seeds 5] [--seed0 0] [--rule max]

For each noise level, margin and risk: collisions summed over the seeds, runs with a collision,
the worst clearance of any run, the mean closed-loop cost and RMS error (the same seeds, hence the
same noise sequences, in every cell).  ``risk none`` is the fixed margin alone; with a risk the
margin is the chance constraints' floor, ``max(margin, kappa sigma)`` (``--rule sum``:
``margin + kappa sigma``).  The published margin table is ``python -m lab results --parts margins``.
"""

import argparse
import os

import numpy as np

from mpc import Scenario, make_controller, simulate

p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
p.add_argument("--solver", default="fatrop")
p.add_argument("--margins", default="0.1,0.15,0.2")
p.add_argument("--risks", default="none,0.005", help="per-stage violation probabilities, or none")
p.add_argument("--noise", default="1,2", help="multiples of the default noise")
p.add_argument("--rule", default="max", help="margin_rule: max or sum")
p.add_argument("--seeds", type=int, default=5)
p.add_argument("--seed0", type=int, default=0)
p.add_argument("--steps", type=int, default=int(os.environ.get("MPC_EXAMPLE_STEPS", 0)) or None)
args = p.parse_args()

base = Scenario.default() if not args.steps else Scenario.default().replace(steps=args.steps)
seeds = range(args.seed0, args.seed0 + args.seeds)
print(f"{args.solver}, margin_rule {args.rule}, seeds {seeds.start}-{seeds.stop - 1}")
print("| noise | margin | risk | collisions | runs with a collision | worst clearance (m) | mean cost | mean RMS (m) |")
print("|---|---|---|---|---|---|---|---|")
for scale in map(float, args.noise.split(",")):
    for margin in map(float, args.margins.split(",")):
        sc = base.replace(safety_margin=margin, noise={"std": tuple(scale * s for s in base.noise.std)})
        for risk in args.risks.split(","):
            options = {"risk": None} if risk == "none" else {"risk": float(risk), "margin_rule": args.rule}
            controller = make_controller(args.solver, sc, **options)  # built once, reused over the seeds
            runs = [simulate(sc, controller, seed=seed).metrics for seed in seeds]
            hits = [m["collisions"] for m in runs]
            cost, rms = (np.mean([m[key] for m in runs]) for key in ("closed_loop_cost", "rms_position_error"))
            print(
                f"| {scale:g}x | {margin:.2f} | {risk} | {sum(hits)} | {sum(h > 0 for h in hits)} | "
                f"{min(m['min_clearance'] for m in runs):+.3f} | {cost:.1f} | {rms:.4f} |",
                flush=True,
            )
