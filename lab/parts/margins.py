"""The ``margins`` part: the default safety margin against clearance and cost, at 1x-3x the noise (fatrop with
the fixed margin alone, every cell on the same seeds)."""

from __future__ import annotations

from collections import defaultdict
from typing import Any

import numpy as np

from ..results.core import Context, Data, Part, PartOutput, block, pct, seeds_text, table
from .common import default_scenario, seed_count, steps_flag

SOLVER = "fatrop[risk=none]"
#: (noise scale, safety margin) cells
CELLS = (
    (1, 0.0),
    (1, 0.05),
    (1, 0.1),
    (1, 0.15),
    (1, 0.2),
    (1, 0.25),
    (2, 0.15),
    (2, 0.25),
    (3, 0.15),
    (3, 0.25),
)
SEEDS = 20  # from seed 0


def compute(ctx: Context) -> dict[str, Any]:
    """Every cell on the same seeds.

    Parameters
    ----------
    ctx : Context
        The run's context.

    Returns
    -------
    dict
        ``solver``, ``seeds`` and ``cells`` (per ``"Nx/margin"``: noise, margin, collisions, runs with one,
        worst clearance, mean cost, mean RMS).
    """
    from mpc.experiments import RunSettings, Variant, execute, solver_spec

    base = default_scenario(ctx)
    spec = solver_spec(SOLVER)
    cells = ctx.pick(CELLS, ((1, 0.15), (2, 0.15)))
    seeds = list(range(0, seed_count(ctx, SEEDS)))
    variants = [
        Variant(
            f"{scale}x/{margin:.2f}",
            spec.solver,
            base.replace(safety_margin=margin, noise={"std": tuple(scale * s for s in base.noise.std)}),
            spec.options,
        )
        for scale, margin in cells
    ]
    runs = execute(variants, seeds, RunSettings(), workers=ctx.workers)
    rows = {}
    for (scale, margin), v in zip(cells, variants, strict=True):
        ms = [r.metrics for r in runs[v.label]]
        hits = [m["collisions"] for m in ms]
        rows[v.label] = {
            "noise": scale,
            "margin": margin,
            "collisions": int(sum(hits)),
            "runs_with_collision": int(sum(h > 0 for h in hits)),
            "worst_clearance": float(min(m["min_clearance"] for m in ms)),
            "mean_cost": float(np.mean([m["closed_loop_cost"] for m in ms])),
            "mean_rms": float(np.mean([m["rms_position_error"] for m in ms])),
        }
    return {"solver": SOLVER, "seeds": seeds, "cells": rows}


def render(data: Data, ctx: Context) -> PartOutput:
    """The table and its reading.

    Parameters
    ----------
    data : mapping
        :func:`compute`'s numbers.
    ctx : Context
        The run's context.

    Returns
    -------
    PartOutput
        The section.
    """
    from mpc.experiments import solver_spec

    rows, seeds = data["cells"], data["seeds"]
    body = [
        [
            f"{r['noise']}x",
            f"{r['margin']:.2f}",
            r["collisions"],
            r["runs_with_collision"],
            f"{r['worst_clearance']:+.3f}",
            f"{r['mean_cost']:.1f}",
            f"{r['mean_rms']:.4f}",
        ]
        for r in rows.values()
    ]
    t = table(
        ["noise", "margin", "collisions", "runs with a collision", "worst clearance (m)", "mean cost", "mean RMS (m)"],
        body,
    )
    nominal = [r for r in rows.values() if r["noise"] == 1]
    safe = [r["margin"] for r in nominal if r["collisions"] == 0]
    reading = f"{data['solver']}, seeds {seeds_text(seeds)} in every cell. "
    if safe:
        reading += f"At the nominal noise the smallest margin with no collision is {min(safe):.2f} m"
    else:
        reading += "Every cell at the nominal noise had a collision"
    if len(nominal) > 1:
        lo, hi = nominal[0], nominal[-1]
        move = pct(hi["mean_cost"], lo["mean_cost"])
        reading += f"; from {lo['margin']:.2f} to {hi['margin']:.2f} m the mean cost moves {move}"
    worst: dict[int, float] = {}
    for r in rows.values():
        worst[r["noise"]] = min(worst.get(r["noise"], np.inf), r["worst_clearance"])
    reading += "; worst clearance per noise level: " + ", ".join(f"{k}x {v:+.3f} m" for k, v in worst.items()) + "."
    by_margins: dict[str, list[str]] = defaultdict(list)  # the example runs every margin at every noise level
    for scale in dict.fromkeys(r["noise"] for r in rows.values()):
        key = ",".join(f"{r['margin']:g}" for r in rows.values() if r["noise"] == scale)
        by_margins[key].append(f"{scale:g}")
    solver = solver_spec(data["solver"]).solver
    cmds = tuple(
        f"python examples/07_margins_and_risk.py --solver {solver} --risks none --margins {m} --noise {','.join(n)} "
        f"--seeds {len(seeds)} --seed0 0{steps_flag(ctx)}"
        for m, n in by_margins.items()
    )
    return PartOutput(snippets={"margins": reading}, blocks=(block(t, reading),), commands=cmds)


PART = Part(
    "margins", "The default safety margin", compute, render, "fatrop with the fixed margin, 0-0.25 m", ("margins",)
)
