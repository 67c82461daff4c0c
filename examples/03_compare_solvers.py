"""Compare every available solver on the same noise (the same seeds) and write the table and figures.

python examples/03_compare_solvers.py [--steps N] [--seeds N] [--solvers a,b] [--out DIR]
"""

import argparse
import os

from mpc import Scenario
from mpc.experiments import compare

p = argparse.ArgumentParser(description=__doc__)
p.add_argument("--steps", type=int, default=int(os.environ.get("MPC_EXAMPLE_STEPS", 240)))
p.add_argument("--seeds", type=int, default=int(os.environ.get("MPC_EXAMPLE_SEEDS", 5)))
p.add_argument("--solvers", default="all", help="names or patterns; 'all' = every available solver")
p.add_argument("--out", default="out/03_compare")
args = p.parse_args()

scenario = Scenario.default().replace(steps=args.steps)
result = compare(scenario, args.solvers, seeds=args.seeds, progress=None)  # bar on a terminal only
print(result.markdown())

best = min(result.solvers.values(), key=lambda a: a["closed_loop_cost"]["mean"])
print(
    f"lowest mean closed-loop cost: {best['solver']} ({best['closed_loop_cost']['mean']:.1f}, "
    f"median step {best['step_time_ms']['median']:.2f} ms)"
)

noise_free = compare(scenario, ["ipopt"], noise=False)  # adds the oracle yardstick
print(f"noise-free ipopt / whole-run optimum: {noise_free.solvers['ipopt']['oracle_ratio']:.4f}")
print("wrote", ", ".join(map(str, result.write(args.out).values())))
