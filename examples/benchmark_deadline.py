"""Deadline mode on the default scenario: does every step return within the deadline plus the overhead?

    python examples/benchmark_deadline.py --solver osqp --max-step-ms 1
    python examples/benchmark_deadline.py --solver ipopt --max-step-ms 3 [--seed0 10 --seeds 20]
    python examples/benchmark_deadline.py --solver osqp --max-step-ms none   # no deadline: the free tail

One fresh controller per seed, ``simulate(..., max_step_ms=D)``; prints the wall-clock step time's
median / p99 / max, the steps over ``D + DEADLINE_OVERHEAD_MS`` (the stated overhead, 0.5 ms) and the
largest of them, the steps the deadline cut (``deadline: ...`` in trajectory.csv), the collisions and the
mean closed-loop cost.  ``--max-step-ms none`` runs without a deadline and counts the steps over 5 ms (the
issue's "max <= 5 ms" for osqp on the default scenario) instead.
Wall time: run it on a quiet machine.
"""

from __future__ import annotations

import argparse

import numpy as np

from mpc import Scenario, make_controller, simulate
from mpc.controllers.budget import DEADLINE_OVERHEAD_MS, Cut

parser = argparse.ArgumentParser()
parser.add_argument("--solver", default="osqp")
parser.add_argument("--max-step-ms", type=lambda v: None if v == "none" else float(v), default=1.0)
parser.add_argument("--seed0", type=int, default=10)
parser.add_argument("--seeds", type=int, default=20)
args = parser.parse_args()

sc = Scenario.default()
D = args.max_step_ms
limit = 5.0 if D is None else D + DEADLINE_OVERHEAD_MS
ms, cut, collisions, costs = [], 0, 0, []
for seed in range(args.seed0, args.seed0 + args.seeds):
    run = simulate(sc, make_controller(args.solver, sc), seed=seed, max_step_ms=D)
    ms.append(run.step_ms)
    collisions += run.metrics["collisions"]
    costs.append(run.metrics["closed_loop_cost"])
    cut += sum(c is Cut.DEADLINE for c in run.cut_by)
steps = np.concatenate(ms)
over = np.sort(steps[steps > limit])
label = "none" if D is None else f"{D:g}"
print(
    f"{args.solver}, --max-step-ms {label}, seeds {args.seed0}-{args.seed0 + args.seeds - 1}: {steps.size} steps, "
    f"median {np.median(steps):.2f} / p99 {np.percentile(steps, 99):.2f} / max {steps.max():.2f} ms; "
    f"{over.size} over {limit:g} ms (largest {over[-1] if over.size else float('nan'):.2f}); "
    f"{cut} cut by the deadline; {collisions} collisions; mean cost {np.mean(costs):.1f}"
)
