"""The ``reliability`` part: the default scenario at 1x, 2x and 3x its noise, 100 seeds from 0: runs with a
collision, the worst clearance, solver failures and the cost of every controller."""

from __future__ import annotations

from typing import Any

from ..results.core import Context, Data, Part, PartOutput, block, seeds_text, table
from .common import GUIDED, QUICK_STEPS, bundled, labels, scenario_flag, seed_count, slim, steps_flag

SOLVERS = ("ipopt", "osqp", "gpi", *GUIDED)
#: (noise level, bundled scenario or None for the default)
NOISE: tuple[tuple[str, str | None], ...] = (("1x", None), ("2x", "noise_2x.toml"), ("3x", "noise_3x.toml"))
SEEDS = 100  # from seed 0


def compute(ctx: Context) -> dict[str, Any]:
    """Every solver at every noise level, on the same seeds.

    Parameters
    ----------
    ctx : Context
        The run's context.

    Returns
    -------
    dict
        ``seeds``, ``scenarios`` (level -> bundled name, None for the default) and ``levels`` (level -> label ->
        :func:`~lab.parts.common.slim`'s numbers and ``runs_with_collision``).
    """
    from mpc.experiments import compare

    seeds = list(range(0, seed_count(ctx, SEEDS, 2)))
    rows: dict[str, dict[str, Any]] = {}
    for level, name in NOISE:
        sc = bundled(name)
        if ctx.quick:
            sc = sc.replace(steps=QUICK_STEPS)
        result = compare(sc, list(SOLVERS), seeds, workers=ctx.workers)
        rows[level] = {
            label: {**slim(a), "runs_with_collision": int(sum(r.metrics["collisions"] > 0 for r in result.runs[label]))}
            for label, a in result.solvers.items()
        }
    return {"seeds": seeds, "scenarios": dict(NOISE), "levels": rows}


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
    seeds, rows = data["seeds"], data["levels"]
    body = [
        [
            level,
            label,
            r["runs"],
            f"{r['collisions']} ({r['runs_with_collision']})",
            f"{r['min_clearance']:+.3f}",
            r["failures"],
            f"{r['cost']:.1f} ± {r['cost_std']:.1f}",
        ]
        for level, by in rows.items()
        for label, r in by.items()
    ]
    t = table(
        ["noise", "solver", "runs", "collisions (runs with one)", "worst clearance [m]", "solver failures", "cost"],
        body,
    )
    parts = [
        f"at {level}: " + ", ".join(f"{label} {r['runs_with_collision']}" for label, r in by.items())
        for level, by in rows.items()
    ]
    reading = (
        f"Runs with a collision, of {len(seeds)} per solver and noise level (seeds {seeds_text(seeds)}), "
        + "; ".join(parts)
        + ". The CECs' margins come from the chance constraints (the predicted spread of the error); GPI's policy is "
        "solved for the noise it meets."
    )
    cmds = tuple(
        f"mpc-track compare --solvers {labels(list(by))} --seed 0 --seeds {len(seeds)}"
        f"{scenario_flag(data['scenarios'][level])}{steps_flag(ctx)}"
        for level, by in rows.items()
    )
    return PartOutput(snippets={"reliability": reading}, blocks=(block(t, reading),), commands=cmds)


PART = Part(
    "reliability",
    "Reliability: 1x, 2x and 3x the noise",
    compute,
    render,
    "100 seeds per noise level",
    ("reliability",),
)
