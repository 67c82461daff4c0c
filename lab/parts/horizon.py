"""The ``horizon`` part: step time and cost against the horizon T, the scaling figure, and two plain references
(a textbook fatrop OCP against ``fatrop``, a hand-written RTI against ``osqp``); the study is
:mod:`lab.studies.horizon`, the tables below are rendered from its numbers."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from ..results.core import Context, Data, Part, PartOutput, block, pct, ratio, table
from ..studies import horizon as h
from .common import QUICK_STEPS, labels

SEED = 10


def compute(ctx: Context) -> dict[str, Any]:
    """The sweep over the horizons (and its figure, ``scaling.png``), the fatrop and RTI references.

    Parameters
    ----------
    ctx : Context
        The run's context.

    Returns
    -------
    dict
        ``steps``, ``seed``, ``solvers`` (``{solver: {T: measure}}``), ``fatrop_reference`` (``{T: row}``),
        ``rti_reference`` (per label).
    """
    steps = ctx.pick(240, QUICK_STEPS)
    horizons = ctx.pick(h.HORIZONS, h.QUICK_HORIZONS)
    results = h.sweep_horizons(h.horizon_solvers(), horizons, steps, SEED)
    ctx.folder.mkdir(parents=True, exist_ok=True)
    h.scaling_figure(results, SEED, ctx.folder / "scaling.png")
    return {
        "steps": steps,
        "seed": SEED,
        "solvers": {s: {str(T): r for T, r in by_T.items()} for s, by_T in results.items()},
        "fatrop_reference": {str(T): r for T, r in h.fatrop_rows(horizons, steps, SEED).items()},
        "rti_reference": h.rti_reference(steps, SEED),
    }


def _by_T(rows: Mapping[str, Any]) -> dict[int, Any]:
    return {int(T): r for T, r in rows.items()}


def render(data: Data, ctx: Context) -> PartOutput:
    """The four tables and their readings, and the figure.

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
    results = {s: _by_T(by_T) for s, by_T in data["solvers"].items()}
    fat, rti = _by_T(data["fatrop_reference"]), data["rti_reference"]
    steps, seed = data["steps"], data["seed"]
    horizons = list(next(iter(results.values())))
    common = f"--horizons {' '.join(map(str, horizons))} --steps {steps} --seed {seed}"
    bench = "python -m lab.benchmarks.qp"
    return PartOutput(
        snippets={
            "horizon": reading(results),
            "fatrop-reference": fatrop_reading(fat),
            "rti-reference": rti_reading(rti),
        },
        blocks=(
            block(time_table(results), "", f"Median / p95 step (ms), default scenario, seed {seed}, {steps} steps:"),
            block(cost_table(results), reading(results), "Closed-loop cost (collisions) in the same runs:"),
            block(
                fatrop_table(fat),
                fatrop_reading(fat),
                "fatrop against a plain fatrop OCP of the same problem (both with the fixed margin, one plan):",
            ),
            block(
                rti_table(rti),
                rti_reading(rti),
                f"osqp against a plain hand-written RTI of the same QP (T = 10, seed {seed}):",
            ),
        ),
        commands=(
            f"{bench} --solvers {labels(list(results))} {common} --plot scaling.png",
            f"{bench} {common} --fatrop-reference --references-only",
            f"{bench} --steps {steps} --seed {seed} --rti-reference --references-only",
        ),
        figures=(ctx.folder / "scaling.png",),
    )


def time_table(results: Mapping[str, Mapping[int, Mapping[str, Any]]]) -> str:
    """Median / p95 step per solver and horizon, and ipopt's median over osqp's where both ran.

    Parameters
    ----------
    results : mapping
        :func:`lab.studies.horizon.sweep_horizons`'s result.

    Returns
    -------
    str
        The markdown table.
    """
    solvers = list(results)
    horizons = list(next(iter(results.values())))
    both = "osqp" in results and "ipopt" in results
    head = ["T", *(f"{s} median / p95 (ms)" for s in solvers)] + (["ipopt / osqp (median)"] if both else [])
    rows = []
    for T in horizons:
        cells = [f"{results[s][T]['median']:.3f} / {results[s][T]['p95']:.3f}" for s in solvers]
        if both:
            cells.append(ratio(results["ipopt"][T]["median"], results["osqp"][T]["median"], 1))
        rows.append([T, *cells])
    return table(head, rows)


def cost_table(results: Mapping[str, Mapping[int, Mapping[str, Any]]]) -> str:
    """Closed-loop cost (collisions) per solver and horizon.

    Parameters
    ----------
    results : mapping
        :func:`lab.studies.horizon.sweep_horizons`'s result.

    Returns
    -------
    str
        The markdown table.
    """
    solvers = list(results)
    horizons = list(next(iter(results.values())))
    rows = [[T, *(f"{results[s][T]['cost']:.2f} ({results[s][T]['collisions']})" for s in solvers)] for T in horizons]
    return table(["T", *(f"{s} cost (collisions)" for s in solvers)], rows)


def reading(results: Mapping[str, Mapping[int, Mapping[str, Any]]]) -> str:
    """What the two tables say, from their numbers.

    Parameters
    ----------
    results : mapping
        :func:`lab.studies.horizon.sweep_horizons`'s result.

    Returns
    -------
    str
        One paragraph.
    """
    horizons = list(next(iter(results.values())))
    lo, hi = horizons[0], horizons[-1]
    growth = [
        f"{s} {results[s][lo]['median']:.3f} -> {results[s][hi]['median']:.3f} ms "
        f"({ratio(results[s][hi]['median'], results[s][lo]['median'], 1)})"
        for s in results
    ]
    text = f"Median step from T = {lo} to T = {hi} ({hi / lo:g}x the horizon): " + "; ".join(growth) + "."
    if "osqp" in results and "ipopt" in results:
        gaps = ", ".join(f"T = {T}: {pct(results['osqp'][T]['cost'], results['ipopt'][T]['cost'])}" for T in horizons)
        text += f" osqp's closed-loop cost against ipopt's: {gaps}."
    fails = {s: sum(r["failures"] for r in by_T.values()) for s, by_T in results.items()}
    failed = [f"{s} {n}" for s, n in fails.items() if n]
    text += f" Failed steps: {', '.join(failed) if failed else 'none'}."
    return text


def fatrop_table(rows: Mapping[int, Mapping[str, Any]]) -> str:
    """The fatrop reference's table.

    Parameters
    ----------
    rows : mapping
        :func:`lab.studies.horizon.fatrop_rows`'s result.

    Returns
    -------
    str
        The markdown table.
    """
    head = [
        "T",
        "fatrop median (ms)",
        "plain fatrop OCP median (ms)",
        "ratio",
        "median abs u_0 difference",
        "steps with u_0 apart > 1e-3",
    ]
    body = [
        [T, f"{r['fatrop']:.3f}", f"{r['plain']:.3f}", f"{r['ratio']:.2f}x", f"{r['median_du0']:.1e}", r["steps_apart"]]
        for T, r in rows.items()
    ]
    return table(head, body)


def fatrop_reading(rows: Mapping[int, Mapping[str, Any]]) -> str:
    """What the fatrop reference's table says.

    Parameters
    ----------
    rows : mapping
        :func:`lab.studies.horizon.fatrop_rows`'s result.

    Returns
    -------
    str
        One paragraph.
    """
    ratios = [r["ratio"] for r in rows.values()]
    apart = sum(r["steps_apart"] for r in rows.values())
    return (
        f"The project's fatrop takes {min(ratios):.2f}x-{max(ratios):.2f}x the plain OCP's median step over "
        f"T = {', '.join(map(str, rows))}; the first controls agree to a median of at most "
        f"{max(r['median_du0'] for r in rows.values()):.1e}, with {apart} step(s) in all where they differ by more "
        "than 1e-3 (the same solver on the same states: what is left is the controller's own bookkeeping)."
    )


def rti_table(rows: Mapping[str, Mapping[str, Any]]) -> str:
    """The RTI reference's table.

    Parameters
    ----------
    rows : mapping
        :func:`lab.studies.horizon.rti_reference`'s result.

    Returns
    -------
    str
        The markdown table.
    """
    head = [
        "controller",
        "median step (ms)",
        "per repetition (ms)",
        "/ reference (median; per repetition)",
        "closed-loop cost",
        "collisions",
    ]
    body = [
        [
            label,
            f"{r['median']:.3f}",
            " / ".join(f"{m:.3f}" for m in r["rep_medians"]),
            f"{r['ratio']:.2f}x ({' / '.join(f'{x:.2f}' for x in r['rep_ratios'])})",
            f"{r['cost']:.2f}",
            r["collisions"],
        ]
        for label, r in rows.items()
    ]
    return table(head, body)


def rti_reading(rows: Mapping[str, Mapping[str, Any]]) -> str:
    """What the RTI reference's table says.

    Parameters
    ----------
    rows : mapping
        :func:`lab.studies.horizon.rti_reference`'s result.

    Returns
    -------
    str
        One paragraph.
    """
    labels = list(rows)
    ref = rows[labels[0]]
    parts = [
        f"{label} takes {r['ratio']:.2f}x its median step ({min(r['rep_ratios']):.2f}-{max(r['rep_ratios']):.2f}x "
        f"over the repetitions) and costs {pct(r['cost'], ref['cost'])} against it"
        for label, r in rows.items()
        if label != labels[0]
    ]
    reps = len(ref["rep_medians"])
    return (
        f"Against the plain hand-written RTI of the same QP ({reps} alternating repetitions in one process): "
        + "; ".join(parts)
        + ". The reference has none of the project's machinery (chance constraints, converged re-solves, the "
        "stopped-stage correction, candidate plans) and calls OSQP through its public Python API; its last row "
        "calls OSQP's extension object directly, as the project does."
    )


PART = Part(
    "horizon",
    "Step time against horizon",
    compute,
    render,
    "T = 5..80, the fatrop and plain-RTI references",
    ("horizon", "fatrop-reference", "rti-reference"),
)
