"""Define a scenario in code: a waypoint reference (a rounded square) around custom obstacles.

python examples/02_custom_scenario_waypoints.py [--steps N] [--out DIR]
"""

import argparse
import os

import numpy as np

from mpc import Scenario, make_controller, simulate
from mpc.io import write_run
from mpc.scenario import CostWeights, Obstacle, WaypointReference

p = argparse.ArgumentParser(description=__doc__)
p.add_argument("--steps", type=int, default=int(os.environ.get("MPC_EXAMPLE_STEPS", 160)))
p.add_argument("--out", default="out/02_custom_scenario")
args = p.parse_args()

# One waypoint per step (dt = 0.5 s): a superellipse of "radius" 2 m, 80 steps per lap (~0.16 m/step).
s = np.linspace(0, 2 * np.pi, 80, endpoint=False)
points = 2.0 * np.column_stack(
    [np.sign(np.cos(s)) * np.abs(np.cos(s)) ** 0.5, np.sign(np.sin(s)) * np.abs(np.sin(s)) ** 0.5]
)
scenario = Scenario(
    name="square",
    steps=args.steps,
    start=(2.0, -0.5, np.pi / 2),
    reference=WaypointReference(points=points, period_steps=len(points)),
    obstacles=(Obstacle((1.9, 1.9), 0.4), Obstacle((-2.0, 0.0), 0.3)),
    safety_margin=0.1,
    cost=CostWeights(Q=20, q=10, R=2, horizon=12),
)

result = simulate(scenario, make_controller("ipopt", scenario), seed=1)
m = result.metrics
print(
    f"'{scenario.name}': RMS {m['rms_position_error']:.3f} m, min clearance {m['min_clearance']:.3f} m, "
    f"collisions {m['collisions']}, failures {int((~result.ok).sum())}"
)
print("wrote", ", ".join(map(str, write_run(result, args.out).values())))
