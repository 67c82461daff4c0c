"""The ``suite`` part: the leaderboard over the nine procedural families (runs with a collision, stalls, cost over
the best, step times), its per-family table and the figure of every instance."""

from __future__ import annotations

from typing import Any

import numpy as np

from ..results.core import Context, Data, Part, PartOutput, block, leaders, table
from .common import GUIDED, QUICK_STEPS, family_cell, labels, steps_flag

SOLVERS = ("osqp", "ipopt", "gpi", *GUIDED)


def compute(ctx: Context) -> dict[str, Any]:
    """The suite's default instances and seeds of every family (one of each in a quick run), and its files.

    Parameters
    ----------
    ctx : Context
        The run's context.

    Returns
    -------
    dict
        ``instances``, ``seeds``, ``steps``, ``families`` and ``aggregates`` (:func:`mpc.suite.report.aggregates`:
        per family and ``all``, per solver).
    """
    from mpc.suite import report
    from mpc.suite.runner import DEFAULT_INSTANCES, DEFAULT_SEEDS, run_suite

    instances, seeds = ctx.pick((DEFAULT_INSTANCES, DEFAULT_SEEDS), (1, 1))
    steps = ctx.pick(None, QUICK_STEPS)
    result = run_suite(list(SOLVERS), "all", instances, seeds, workers=ctx.workers, steps=steps)
    report.write(result, ctx.folder)
    return {
        "instances": instances,
        "seeds": seeds,
        "steps": steps,
        "families": result.families,
        "aggregates": report.aggregates(result),
    }


def render(data: Data, ctx: Context) -> PartOutput:
    """The leaderboard and the per-family table, their reading and the figure.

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
    from mpc.suite import report

    aggs, instances, seeds = data["aggregates"], data["instances"], data["seeds"]
    families = data["families"]
    overall = aggs[report.OVERALL]
    solvers = list(overall)
    body = [[s, *report.cells(a)] for s, a in overall.items()]
    fewest = leaders({s: a.get("runs_with_collision", np.inf) for s, a in overall.items()})
    cheapest = leaders({s: a.get("cost_ratio", {}).get("median", np.inf) for s, a in overall.items()})
    reading = (
        f"{len(families)} families x {instances} instance(s) x {seeds} seed(s) per solver: fewest runs with a "
        f"collision: {fewest}; lowest median cost / best: {cheapest}; "
        + ", ".join(
            f"{s} {a.get('runs_with_collision', 0)} colliding and {a.get('stalled_runs', 0)} stalled runs"
            for s, a in overall.items()
        )
        + "."
    )
    fam_rows = [
        [
            s,
            *(
                f"{family_cell(aggs[f][s])} · {aggs[f][s]['cost_ratio']['median']:.2f} · "
                f"{aggs[f][s]['step_ms']['median']:.2f}"
                if aggs[f][s].get("runs")
                else "n/a"
                for f in families
            ),
        ]
        for s in solvers
    ]
    flags = f" --instances {instances} --seeds {seeds}{steps_flag(ctx)}" if ctx.quick else ""
    return PartOutput(
        snippets={"suite": reading},
        blocks=(
            block(table(["solver", *report.COLUMNS], body), reading, "All families:"),
            block(
                table(["solver", *families], fam_rows),
                "",
                "Per family: runs with a collision (collisions), stalls if any · cost / best median · "
                "step median [ms]:",
            ),
        ),
        commands=(f"mpc-track suite --solvers {labels(solvers)}{flags} --workers {ctx.workers} --out suite",),
        figures=(ctx.folder / "suite.png",),
    )


PART = Part("suite", "The scenario suite (leaderboard)", compute, render, "nine families, the leaderboard", ("suite",))
