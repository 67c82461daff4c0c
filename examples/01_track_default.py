"""Track the default scenario (docs/problem.md) with the exact CEC (IPOPT) and write its files and an animation.

python examples/01_track_default.py [--steps N] [--solver NAME] [--out DIR]
"""

import argparse
import os

from mpc import Scenario, make_controller, simulate
from mpc.animate import animate_run
from mpc.io import write_run

p = argparse.ArgumentParser(description=__doc__)
p.add_argument("--steps", type=int, default=int(os.environ.get("MPC_EXAMPLE_STEPS", 240)))
p.add_argument("--solver", default="ipopt")
p.add_argument("--out", default="out/01_track_default")
args = p.parse_args()

scenario = Scenario.default().replace(steps=args.steps)
controller = make_controller(args.solver, scenario)  # any name from `mpc-track solvers`
result = simulate(scenario, controller, seed=10, record_plans=True)

s = result.summary()
print(
    f"{s['solver']}: final_error {s['final_error']:.2f}, RMS {s['rms_position_error']:.3f} m, "
    f"cost {s['closed_loop_cost']:.1f}, collisions {s['collisions']}, failures {s['solver_failures']}, "
    f"step median {s['step_time_ms']['median']:.2f} ms"
)
files = write_run(result, args.out)  # summary.json, trajectory.csv, trajectory.png
files["animation"] = animate_run(result, os.path.join(args.out, "run.gif"))
print("wrote", ", ".join(map(str, files.values())))
