"""The ``compare`` part: the solvers side by side on the default scenario, over 20 seeds, with four figures and
the README's picture (one frame of a guided run beside the first disc)."""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

from mpc.scenario import Scenario

from ..results.core import Context, Data, Part, PartOutput, block, pct, ratio
from .common import GUIDED, default_scenario, labels, seed_count, slim, steps_flag

SOLVERS = ("baseline", "ipopt", "fatrop", "osqp", "osqp-sqp", "gpi", *GUIDED)
SEEDS = 20
#: the README's picture: this solver's run at the first seed, the frame at this step (beside the first disc)
STILL_SOLVER, STILL_STEP = "osqp-gpi", 54
#: the figures, in page order (``still`` is the README's picture; the others :meth:`ComparisonResult.write`'s)
FIGURES = ("still", "trajectories", "position_error", "step_times", "tradeoff")


def compute(ctx: Context) -> dict[str, Any]:
    """Every solver on the default scenario's seeds, serially (the step-time columns compare within the table).

    Parameters
    ----------
    ctx : Context
        The run's context.

    Returns
    -------
    dict
        ``scenario``, ``steps``, ``seeds``, ``noise``, ``solvers`` (per label the table's numbers) and
        ``aggregates`` (per label :func:`mpc.experiments.aggregate`'s entry).
    """
    from mpc.experiments import compare

    sc = default_scenario(ctx)
    result = compare(sc, list(SOLVERS), seed_count(ctx, SEEDS, 2))
    result.write(ctx.folder)
    _still(sc, STILL_SOLVER, result.seeds[0], ctx.folder / "still.png")
    return {
        "scenario": sc.name,
        "steps": sc.steps,
        "seeds": result.seeds,
        "noise": result.noise,
        "solvers": {label: slim(a) for label, a in result.solvers.items()},
        "aggregates": result.solvers,
    }


def _still(sc: Scenario, solver: str, seed: int, path: Path) -> Path:
    """One frame of ``solver``'s run on ``sc`` at ``seed`` (its plan, and a guide's beside it): the README's picture."""
    from mpc.animate import still_frame
    from mpc.registry import make_controller
    from mpc.simulate import simulate

    run = simulate(sc, make_controller(solver, sc), seed=seed, record_plans=True)
    return still_frame(run, path, step=min(STILL_STEP, run.steps))


def reading(rows: Mapping[str, Mapping[str, Any]], yardstick: str = "ipopt") -> str:
    """What the comparison table says: each solver's cost and median step against ``yardstick``'s.

    Parameters
    ----------
    rows : mapping
        Per label, :func:`~lab.parts.common.slim`'s numbers.
    yardstick : str
        The label the others are compared with (the exact NLP); the lowest-cost one if absent.

    Returns
    -------
    str
        One paragraph.
    """
    if yardstick not in rows:
        yardstick = min(rows, key=lambda k: rows[k]["cost"])
    y = rows[yardstick]
    cmp = [
        f"{label} {pct(r['cost'], y['cost'])} at {ratio(r['step_median_ms'], y['step_median_ms'])} its median step "
        f"({r['step_median_ms']:.3f} ms)"
        for label, r in rows.items()
        if label != yardstick
    ]
    hits = [f"{label} {r['collisions']}" for label, r in rows.items() if r["collisions"]]
    fails = [f"{label} {r['failures']}" for label, r in rows.items() if r["failures"]]
    best = min(rows, key=lambda k: rows[k]["cost"])
    return (
        f"Mean closed-loop cost against {yardstick}'s ({y['cost']:.1f}, median step {y['step_median_ms']:.3f} ms): "
        + "; ".join(cmp)
        + f". Lowest mean cost: {best}. Collisions (steps, all runs): {', '.join(hits) if hits else 'none'}; "
        f"failed solver steps: {', '.join(fails) if fails else 'none'}."
    )


def render(data: Data, ctx: Context) -> PartOutput:
    """The table (the ``compare`` snippet), its reading and the figures.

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
    from mpc.experiments.report import markdown_table

    md = markdown_table(data["aggregates"], data["seeds"], data["noise"]).strip()
    return PartOutput(
        blocks=(block(md, reading(data["solvers"])),),
        commands=(
            f"mpc-track compare --solvers {labels(list(data['solvers']))} --seeds {len(data['seeds'])}"
            f"{steps_flag(ctx)} --out compare",
        ),
        figures=tuple(ctx.folder / f"{name}.png" for name in FIGURES),
        snippets={"compare": md, "compare-reading": reading(data["solvers"])},
    )


PART = Part(
    "compare",
    "The solvers side by side (default scenario)",
    compute,
    render,
    "compare, 20 seeds, four figures",
    ("compare", "compare-reading"),
)
