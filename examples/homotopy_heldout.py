"""Candidate plans (homotopy on) against one plan (off) on held-out layouts, side by side in one process.

    python examples/homotopy_heldout.py [--seeds 10] [--solvers osqp,ipopt] [--layouts all]

Layouts (none in scenarios/, none used to choose the defaults of mpc.controllers.homotopy):
``circle-centred`` (circle.toml's reference, a disc centred on it at 225 deg), ``figure8-crossing``
(figure8.toml started 6 steps on, plus a disc on the self-crossing), ``corner-straight`` (corner.toml's L path, its disc
moved further along the straight), and ``default`` (the problem itself).  Prints, per solver and
layout, for homotopy off and on: mean closed-loop cost, collisions (all seeds), solver failures,
pooled step time median / p99 / max (ms) and the on/off ratios of cost and median step time.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
from pathlib import Path

import numpy as np

from mpc.registry import make_controller
from mpc.scenario import Obstacle, load_scenario
from mpc.simulate import simulate

ROOT = Path(__file__).resolve().parents[1] / "scenarios"


def layouts() -> dict:
    circle = load_scenario(ROOT / "circle.toml")
    a = math.radians(225.0)
    figure8 = load_scenario(ROOT / "figure8.toml")
    corner = load_scenario(ROOT / "corner.toml")
    return {
        "circle-centred": circle.replace(
            name="circle-centred", obstacles=(Obstacle((1.5 * math.cos(a), 1.5 * math.sin(a)), 0.35),)
        ),
        "figure8-crossing": crossing(figure8),
        "corner-straight": corner.replace(name="corner-straight", obstacles=(Obstacle((0.9, -1.0), 0.3),)),
        "default": load_scenario(None),
    }


def crossing(figure8):
    """figure8.toml plus a disc on its self-crossing, the reference started 6 steps later (off the disc)."""
    (fa, fb), offset = figure8.reference.frequency, 6 * figure8.dt
    ref = dataclasses.replace(figure8.reference, phase=(fa * offset, fb * offset))
    moved = figure8.replace(name="figure8-crossing", reference=ref)
    return moved.replace(start=tuple(moved.reference_at(0)), obstacles=figure8.obstacles + (Obstacle((0.0, 0.0), 0.3),))


def measure(solver: str, scenario, seeds, homotopy: bool) -> dict:
    c = make_controller(solver, scenario, candidates=homotopy)
    runs = [simulate(scenario, c, seed=s) for s in seeds]
    ms = np.concatenate([r.step_ms for r in runs])
    summaries = [r.summary() for r in runs]
    return {
        "cost": float(np.mean([s["closed_loop_cost"] for s in summaries])),
        "collisions": int(sum(s["collisions"] for s in summaries)),
        "failures": int(sum(s["solver_failures"] for s in summaries)),
        "median": float(np.median(ms)),
        "p99": float(np.percentile(ms, 99)),
        "max": float(ms.max()),
        "candidate_steps": float(np.mean([np.mean(np.asarray(r.step_extras["candidates"]) > 1) for r in runs])),
    }


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seeds", type=int, default=10)
    p.add_argument("--first-seed", type=int, default=0)
    p.add_argument("--solvers", default="osqp,ipopt")
    p.add_argument("--layouts", default="all")
    args = p.parse_args()
    all_layouts = layouts()
    names = list(all_layouts) if args.layouts == "all" else args.layouts.split(",")
    seeds = range(args.first_seed, args.first_seed + args.seeds)
    print(
        "| solver | layout | homotopy | cost | collisions | failures | median ms | p99 ms | max ms "
        "| steps with candidates |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|")
    for solver in args.solvers.split(","):
        for name in names:
            sc = all_layouts[name]
            res = {h: measure(solver, sc, seeds, h) for h in (False, True)}
            for h, m in res.items():
                print(
                    f"| {solver} | {name} | {'on' if h else 'off'} | {m['cost']:.1f} | {m['collisions']} | "
                    f"{m['failures']} | {m['median']:.3f} | {m['p99']:.3f} | {m['max']:.1f} | "
                    f"{100 * m['candidate_steps']:.0f} % |"
                )
            print(
                f"| {solver} | {name} | on/off | {res[True]['cost'] / res[False]['cost']:.3f} | | | "
                f"{res[True]['median'] / res[False]['median']:.2f} | "
                f"{res[True]['p99'] / res[False]['p99']:.2f} | | |",
                flush=True,
            )


if __name__ == "__main__":
    main()
