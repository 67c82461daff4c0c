"""Solver variants on chosen suite instances and seeds: the tuning and held-out cases no README table uses.

    python examples/11_suite_cases.py "ipopt[terminal=gpi],ipopt[terminal=gpi,candidates=true]" \\
        --families on-path,field --instances 10,11,12,13 --seeds 1000,1001,1002 [--steps N] [--max-step-ms D]

``mpc-track suite`` runs instances 0..N-1 (the README's tables); defaults are chosen on other instances
and seeds (docs/design.md), which this runs.  Per variant and family: runs with a collision (collisions),
stalled runs (position error over 1 m on more than 10 % of the steps, as the suite counts them), mean
closed-loop cost and the pooled step time median / p99 / max (ms).  One process, variants one after the
other: compare step times within one output.
"""

from __future__ import annotations

import argparse
import os

import numpy as np

from mpc import make_controller, simulate
from mpc.experiments.runner import solver_specs
from mpc.suite import FAMILIES
from mpc.suite.report import STALL_FRACTION, stall_fraction

parser = argparse.ArgumentParser()
parser.add_argument("solvers", help="comma-separated variants, e.g. 'osqp,osqp[candidates=true]'")
parser.add_argument("--families", default="on-path,field,gate,crossing,waypoints")
parser.add_argument("--instances", default="10,11,12,13")
parser.add_argument("--seeds", default="1000,1001,1002")
parser.add_argument("--steps", type=int, default=int(os.environ.get("MPC_EXAMPLE_STEPS", 0)) or None)
parser.add_argument("--max-step-ms", type=float, default=None, help="deadline mode, as simulate(max_step_ms=D)")
args = parser.parse_args()
instances = [int(i) for i in args.instances.split(",")]
seeds = [int(s) for s in args.seeds.split(",")]

for spec in solver_specs(args.solvers):
    for family in args.families.split(","):
        hit, collisions, stalls, costs, ms = 0, 0, 0, [], []
        for i in instances:
            scenario = FAMILIES[family](i)
            if args.steps:
                scenario = scenario.replace(steps=args.steps)
            controller = make_controller(spec.solver, scenario, **dict(spec.options))
            for seed in seeds:
                run = simulate(scenario, controller, seed=seed, max_step_ms=args.max_step_ms)
                hit += run.metrics["collisions"] > 0
                collisions += run.metrics["collisions"]
                stalls += stall_fraction(run) > STALL_FRACTION
                costs.append(run.metrics["closed_loop_cost"])
                ms.append(run.step_ms)
        t = np.concatenate(ms)
        print(
            f"{spec.label:40s} {family:10s} {hit} ({collisions}) runs colliding, {stalls} stalled, "
            f"cost {np.mean(costs):8.1f}, step {np.median(t):.2f} / {np.percentile(t, 99):.2f} / {t.max():.2f} ms",
            flush=True,
        )
