"""Solve a GPI policy on a grid of the tracking error, look at its value function, and track with it.

    python examples/06_gpi_policy.py [--preset small|default|course] [--steps N] [--out DIR]

Plots V(t, ex, ey, etheta = 0) at four stages t as heat maps: low value (cheap to track from) near
zero error, walls where p~ + r_t would leave the free space (an obstacle or the workspace edge, with the margin).
"""

import argparse
import os

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from mpc import Scenario, make_controller, simulate  # noqa: E402

from dp.grid import preset  # noqa: E402
from dp.policy import save_policy, solve_policy  # noqa: E402

p = argparse.ArgumentParser(description=__doc__)
p.add_argument("--preset", default="small", help="grid preset (small solves in about a second)")
p.add_argument("--steps", type=int, default=int(os.environ.get("MPC_EXAMPLE_STEPS", 240)))
p.add_argument("--out", default="out/06_gpi_policy")
args = p.parse_args()

scenario = Scenario.default()
grid = preset(args.preset)
policy, result = solve_policy(scenario, grid)  # value iteration's generalisation, gamma 0.95
print(
    f"{result.method}: {policy.info['states']:,} states x {policy.info['controls']} controls, "
    f"{result.iterations} sweeps, converged {result.converged}, solve {result.time_s:.2f} s"
)
os.makedirs(args.out, exist_ok=True)
save_policy(policy, os.path.join(args.out, "policy.npz"))  # reload with dp.policy.load_policy(path, scenario)

x, y, th = grid.x_axis.nodes, grid.y_axis.nodes, grid.theta_axis.nodes
i0 = int(np.argmin(np.abs(th)))  # the heading-error node nearest zero
fig, axes = plt.subplots(1, 4, figsize=(14, 3.6), constrained_layout=True)
for ax, t in zip(axes, (0, 25, 50, 75), strict=True):
    im = ax.pcolormesh(x, y, policy.value[t, i0].T, shading="nearest", cmap="viridis")
    ax.set(title=f"V(t={t}, ex, ey, eθ≈0)", xlabel="ex [m]", ylabel="ey [m]", aspect="equal")
fig.colorbar(im, ax=axes, shrink=0.8)
fig.savefig(os.path.join(args.out, "value_slices.png"), dpi=100)

run = simulate(
    scenario.replace(steps=args.steps),
    make_controller("gpi", scenario.replace(steps=args.steps), policy=os.path.join(args.out, "policy.npz")),
)
m = run.metrics
print(
    f"gpi ({args.preset}): final_error {m['final_error']:.1f}, RMS {m['rms_position_error']:.3f} m, "
    f"collisions {m['collisions']}; wrote {args.out}/value_slices.png"
)
