"""The ``course`` part: the course report's IPOPT tables (docs/problem.md: the effect of T, Q, q and R),
reproduced with ``ipopt`` beside the report's own figures, which are data (``lab/data/course.json``)."""

from __future__ import annotations

import json
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from ..results.core import Context, Data, Part, PartOutput, block, table
from .common import default_scenario, steps_flag

SOLVER = "ipopt"
#: the course report's figures: its (Q, q, R, T) rows, the points its IPOPT failed at, the points run
COURSE_FILE = Path(__file__).resolve().parents[1] / "data" / "course.json"

Key = tuple[int, int, int, int]


def course_report() -> tuple[dict[Key, tuple[float, float]], tuple[Key, ...], tuple[Key, ...]]:
    """The course report's figures, from :data:`COURSE_FILE`.

    Returns
    -------
    tuple
        ``{(Q, q, R, T): (average step [ms], final error)}``, the points its IPOPT failed at, and the points
        the part runs (its tables II-V).
    """
    data = json.loads(COURSE_FILE.read_text(encoding="utf-8"))
    rows = {(r["Q"], r["q"], r["R"], r["T"]): (r["avg_step_ms"], r["final_error"]) for r in data["rows"]}
    failed = tuple((r["Q"], r["q"], r["R"], r["T"]) for r in data["failed"])
    return rows, failed, tuple(tuple(p) for p in data["points"])


def compute(ctx: Context) -> dict[str, Any]:
    """Every point of the report's tables, once each, in one process (the step times compare).

    Parameters
    ----------
    ctx : Context
        The run's context.

    Returns
    -------
    dict
        ``solver``, ``seed``, ``steps`` and ``rows`` (per ``Q=..,q=..,R=..,T=..``: ours and the report's).
    """
    from mpc.experiments import RunSettings, Variant, execute, solver_spec

    report, failed, points = course_report()
    base = default_scenario(ctx)
    spec = solver_spec(SOLVER)
    variants = [
        Variant(
            f"Q={Q},q={q},R={R},T={T}",
            spec.solver,
            base.replace(cost={"Q": Q, "q": q, "R": R, "horizon": T}),
            spec.options,
        )
        for Q, q, R, T in points
    ]
    seed = base.noise.seed
    runs = execute(variants, [seed], RunSettings())
    rows = {}
    for (Q, q, R, T), v in zip(points, variants, strict=True):
        s = runs[v.label][0].summary()
        rep = report.get((Q, q, R, T))
        rows[v.label] = {
            "Q": Q,
            "q": q,
            "R": R,
            "T": T,
            "final_error": s["final_error"],
            "mean_step_ms": s["step_time_ms"]["mean"],
            "failures": s["solver_failures"],
            "report_final_error": None if rep is None else rep[1],
            "report_step_ms": None if rep is None else rep[0],
            "report_failed": (Q, q, R, T) in failed,
        }
    return {"solver": SOLVER, "seed": seed, "steps": base.steps, "rows": rows}


def _report_error(r: Mapping[str, Any]) -> str:
    """The report's final error, or that its IPOPT failed."""
    if r["report_failed"]:
        return "IPOPT failed"
    return "" if r["report_final_error"] is None else f"{r['report_final_error']:.2f}"


def render(data: Data, ctx: Context) -> PartOutput:
    """The table beside the report's figures, and its reading.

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
    rows, solver = data["rows"], data["solver"]
    body = [
        [
            r["Q"],
            r["q"],
            r["R"],
            r["T"],
            _report_error(r),
            f"{r['final_error']:.2f}" + (f", {r['failures']} failures" if r["failures"] else ""),
            "-" if r["report_step_ms"] is None else f"{r['report_step_ms']:.2f}",
            f"{r['mean_step_ms']:.2f}",
        ]
        for r in rows.values()
    ]
    t = table(["Q", "q", "R", "T", "report: final error", "ours", "report: avg step [ms]", "ours"], body)
    mine = [r["final_error"] for r in rows.values()]
    theirs = [r["report_final_error"] for r in rows.values() if r["report_final_error"] is not None]
    steps_ours = [r["mean_step_ms"] for r in rows.values()]
    steps_theirs = [r["report_step_ms"] for r in rows.values() if r["report_step_ms"] is not None]
    reading = (
        f"{solver} on seed {data['seed']}, {data['steps']} steps: our final errors span "
        f"{min(mine):.2f}-{max(mine):.2f} "
        f"against the report's {min(theirs):.2f}-{max(theirs):.2f}; our mean step {min(steps_ours):.2f}-"
        f"{max(steps_ours):.2f} ms against its {min(steps_theirs):.2f}-{max(steps_theirs):.2f} ms (it rebuilt a CasADi "
        f"Opti problem every step; we build once and warm-start). Failed steps in all: "
        f"{sum(r['failures'] for r in rows.values())}"
        + ("" if not ctx.quick else "; a quick run's final errors sum fewer steps than the report's")
        + "."
    )
    return PartOutput(
        blocks=(block(t, reading),),
        snippets={"course": reading},
        commands=(
            f"python examples/04_report_tables.py --seeds 1{steps_flag(ctx)}",
            f"mpc-track sweep --solver {solver} --grid Q=10,20,30 --grid horizon=10,15,25 --seeds 1 "
            f"--workers 1{steps_flag(ctx)}",
        ),
    )


PART = Part(
    "course",
    "The course's tables (docs/problem.md), reproduced",
    compute,
    render,
    "ipopt over the report's (Q, q, R, T)",
    ("course",),
)
