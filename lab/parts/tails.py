"""The ``tails`` part: the worst step per suite family (median / p99 / max, pooled over each family's steps),
with and without osqp's per-step budget."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from ..results.core import Context, Data, Part, PartOutput, block, quote, table
from .common import GUIDED, QUICK_STEPS, labels, steps_flag

SOLVERS = ("osqp", "ipopt", *GUIDED)
BUDGETED = ("osqp[step_qps=4,step_iters=600]",)


def tail_stats(result: Any) -> dict[tuple[str, str], dict[str, Any]]:
    """Pooled step-time tails of a suite result per (family or ``all``, solver).

    Parameters
    ----------
    result : mpc.suite.runner.SuiteResult
        The suite's runs.

    Returns
    -------
    dict
        ``{(family, solver): {median, p99, max, steps, collisions}}``; a pair that did not run is absent.
    """
    pooled: dict[tuple[str, str], list[np.ndarray]] = {}
    collisions: dict[tuple[str, str], int] = {}
    for r in result.runs:
        if r.result is None:
            continue
        for key in ((r.family, r.solver), ("all", r.solver)):
            pooled.setdefault(key, []).append(np.asarray(r.result.step_ms))
            collisions[key] = collisions.get(key, 0) + int(r.result.metrics["collisions"])
    out = {}
    for key, chunks in pooled.items():
        ms = np.concatenate(chunks)
        out[key] = {
            "median": float(np.median(ms)),
            "p99": float(np.percentile(ms, 99)),
            "max": float(ms.max()),
            "steps": int(ms.size),
            "collisions": collisions[key],
        }
    return out


def tail_table(families: Sequence[str], solvers: Sequence[str], stats: Mapping[tuple[str, str], Any]) -> str:
    """Median / p99 / max (collisions) per family (rows, then ``all``) and solver (columns).

    Parameters
    ----------
    families, solvers : sequence of str
        Rows and columns.
    stats : mapping
        :func:`tail_stats`'s result.

    Returns
    -------
    str
        The markdown table.
    """
    rows = []
    for fam in [*families, "all"]:
        cells = []
        for s in solvers:
            t = stats.get((fam, s))
            cells.append(
                "n/a" if t is None else f"{t['median']:.2f} / {t['p99']:.2f} / {t['max']:.2f} ({t['collisions']})"
            )
        rows.append([fam, *cells])
    return table(["family", *(f"{s}: median / p99 / max ms (collisions)" for s in solvers)], rows)


def tail_reading(families: Sequence[str], solvers: Sequence[str], stats: Mapping[tuple[str, str], Any]) -> str:
    """Each solver's pooled median, its worst family's p99 and its largest step.

    Parameters
    ----------
    families, solvers : sequence of str
        The table's rows and columns.
    stats : mapping
        :func:`tail_stats`'s result.

    Returns
    -------
    str
        One paragraph.
    """
    parts = []
    for s in solvers:
        fam = [(f, stats[f, s]) for f in families if (f, s) in stats]
        if not fam:
            continue
        worst = max(fam, key=lambda x: x[1]["p99"])
        top = max(fam, key=lambda x: x[1]["max"])
        parts.append(
            f"{s}: median {stats['all', s]['median']:.2f} ms, p99 up to {worst[1]['p99']:.2f} ms ({worst[0]}), "
            f"largest step {top[1]['max']:.2f} ms ({top[0]}), {stats['all', s]['collisions']} collisions"
        )
    return "Pooled over each family's steps: " + "; ".join(parts) + "."


def compute(ctx: Context) -> dict[str, Any]:
    """One instance and seed of every family per solver, in one process (the step times compare).

    Parameters
    ----------
    ctx : Context
        The run's context.

    Returns
    -------
    dict
        ``families``, ``steps``, ``solvers``, ``budgeted`` and ``stats`` (``"family/solver"`` -> tails).
    """
    from mpc.suite.runner import run_suite

    steps = ctx.pick(None, QUICK_STEPS)
    result = run_suite([*SOLVERS, *BUDGETED], "all", instances=1, seeds=1, first_seed=0, steps=steps)
    stats = tail_stats(result)
    return {
        "families": result.families,
        "steps": steps,
        "solvers": list(SOLVERS),
        "budgeted": list(BUDGETED),
        "stats": {f"{fam}/{s}": v for (fam, s), v in stats.items()},
    }


def render(data: Data, ctx: Context) -> PartOutput:
    """The two tables and their readings.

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
    stats = {tuple(k.split("/", 1)): v for k, v in data["stats"].items()}
    fams, solvers, budgeted = data["families"], data["solvers"], data["budgeted"]
    sf = steps_flag(ctx)
    return PartOutput(
        snippets={"tails": tail_reading(fams, solvers, stats), "tails-budget": tail_reading(fams, budgeted, stats)},
        blocks=(
            block(tail_table(fams, solvers, stats), tail_reading(fams, solvers, stats)),
            block(
                tail_table(fams, budgeted, stats),
                tail_reading(fams, budgeted, stats),
                "With a per-step budget (the same runs; what does not fit carries over to the next step):",
            ),
        ),
        commands=(
            f"python -m lab.benchmarks.tail --solvers {labels(solvers)}{sf}",
            f"python -m lab.benchmarks.tail --solvers {quote(labels(budgeted))}{sf}",
        ),
    )


PART = Part(
    "tails",
    "The worst step, per suite family",
    compute,
    render,
    "median / p99 / max step per family",
    ("tails", "tails-budget"),
)
