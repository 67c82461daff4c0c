"""The ``gpi-scenarios`` part: GPI against IPOPT on every bundled scenario the README lists, far starts included:
cost, RMS error, collisions, the steps to reach the path, the steps off GPI's grid."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from mpc.scenario import Scenario

from ..results.core import Context, Data, Part, PartOutput, block, seeds_text, table
from .common import QUICK_STEPS, bundled, labels, scenario_flag, seed_count, steps_flag

SOLVERS = ("gpi", "ipopt")
#: (bundled scenario or None for the default, seeds from 0)
SCENARIOS: tuple[tuple[str | None, int], ...] = (
    (None, 20),
    ("corner.toml", 10),
    ("gpi/s_curve.toml", 10),
    ("gpi/square_loop.toml", 10),
    ("gpi/zigzag.toml", 10),
    ("far_start.toml", 10),
    ("gpi/far_1m.toml", 10),
    ("gpi/far_2m.toml", 10),
)
REACH_M = 0.3


def scenario_runs(scenario: Scenario, solvers: Sequence[str], seeds: Sequence[int], workers: int = 1) -> dict[str, Any]:
    """Every solver on ``scenario``'s seeds: mean cost, RMS, collisions, steps to reach the path, off-grid steps.

    Parameters
    ----------
    scenario : Scenario
        The scenario.
    solvers : sequence of str
        The solvers (the ratios in the table are to the last).
    seeds : sequence of int
        The noise seeds.
    workers : int
        Worker processes.

    Returns
    -------
    dict
        Per solver: ``cost``, ``rms``, ``collisions``, ``runs_with_collision``, ``reach_max``, ``reach_mean``,
        ``never`` (runs that never came within :data:`REACH_M`), ``off_grid``.
    """
    from mpc.experiments import compare

    result = compare(scenario, list(solvers), list(seeds), workers=workers)
    out: dict[str, Any] = {}
    for label, runs in result.runs.items():
        cost, rms, hits, reach, off = [], [], [], [], 0
        for run in runs:
            m = run.metrics
            err = np.linalg.norm(run.states[:, :2] - run.references[:, :2], axis=1)
            close = err < REACH_M
            cost.append(m["closed_loop_cost"])
            rms.append(m["rms_position_error"])
            hits.append(m["collisions"])
            reach.append(int(np.argmax(close)) if close.any() else -1)
            off += int(run.column("off_grid", 0.0).sum())
        r = np.array(reach)
        out[label] = {
            "cost": float(np.mean(cost)),
            "rms": float(np.mean(rms)),
            "collisions": int(sum(hits)),
            "runs_with_collision": int(sum(h > 0 for h in hits)),
            "reach_max": int(r.max()) if (r >= 0).any() else None,
            "reach_mean": float(r[r >= 0].mean()) if (r >= 0).any() else None,
            "never": int((r < 0).sum()),
            "off_grid": off,
        }
    return out


def _reach(r: Mapping[str, Any]) -> str:
    text = "-" if r["reach_max"] is None else str(r["reach_max"])
    return text + (f" ({r['never']} never)" if r["never"] else "")


def gpi_scenarios_table(rows: Mapping[str, Mapping[str, Any]], solvers: Sequence[str]) -> tuple[str, str]:
    """The ``gpi-scenarios`` table and its reading.

    Parameters
    ----------
    rows : mapping
        Per scenario name: ``seeds`` and ``solvers`` (:func:`scenario_runs`' result).
    solvers : sequence of str
        The columns; the ratios are the first's over the last's.

    Returns
    -------
    tuple of str
        The markdown table and its reading.
    """
    first, last = solvers[0], solvers[-1]
    head = [
        "scenario",
        "seeds",
        *(f"{s} cost / RMS [m] / collisions (runs)" for s in solvers),
        f"{first} RMS / {last}'s (cost)",
        f"reach < {REACH_M:g} m: " + " / ".join(solvers) + " (max steps)",
    ]
    body = []
    for name, row in rows.items():
        res = row["solvers"]
        cells = [
            f"{r['cost']:.1f} / {r['rms']:.4f} / {r['collisions']} ({r['runs_with_collision']})"
            for r in (res[s] for s in solvers)
        ]
        body.append(
            [
                f"`{name}`" if name != "default" else name,
                seeds_text(row["seeds"]),
                *cells,
                f"{res[first]['rms'] / res[last]['rms']:.3f} ({res[first]['cost'] / res[last]['cost']:.3f})",
                " / ".join(_reach(res[s]) for s in solvers),
            ]
        )
    better = [n for n, row in rows.items() if row["solvers"][first]["rms"] < row["solvers"][last]["rms"]]
    hits = {s: sum(row["solvers"][s]["collisions"] for row in rows.values()) for s in solvers}
    off = sum(row["solvers"][first].get("off_grid", 0) for row in rows.values())
    reading = (
        f"{first}'s RMS error is below {last}'s on {len(better)} of {len(rows)} scenarios"
        + (f" ({', '.join(better)})" if better else "")
        + "; collisions in all: "
        + ", ".join(f"{s} {n}" for s, n in hits.items())
        + f"; steps off {first}'s grid: {off}. 'reach' counts the steps until the position error is first below "
        f"{REACH_M:g} m (the largest over the seeds)."
    )
    return table(head, body), reading


def compute(ctx: Context) -> dict[str, Any]:
    """Each scenario of :data:`SCENARIOS` with its seeds.

    Parameters
    ----------
    ctx : Context
        The run's context.

    Returns
    -------
    dict
        ``solvers`` (the columns) and ``scenarios`` (per scenario name: ``seeds``, ``steps``, ``solvers``:
        :func:`scenario_runs`' numbers).
    """
    rows: dict[str, dict[str, Any]] = {}
    for name, n in SCENARIOS:
        sc = bundled(name)
        if ctx.quick:
            sc = sc.replace(steps=min(sc.steps, QUICK_STEPS))
        seeds = list(range(0, seed_count(ctx, n)))
        rows[name or "default"] = {
            "seeds": seeds,
            "steps": sc.steps,
            "solvers": scenario_runs(sc, SOLVERS, seeds, ctx.workers),
        }
    return {"solvers": list(SOLVERS), "scenarios": rows}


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
    rows, solvers = data["scenarios"], data["solvers"]
    md, reading = gpi_scenarios_table(rows, solvers)
    cmds = tuple(
        f"python -m lab.benchmarks.gpi_scenarios{scenario_flag(None if name == 'default' else name)} --seed 0 "
        f"--seeds {len(row['seeds'])} --solvers {labels(solvers)}{steps_flag(ctx)}"
        for name, row in rows.items()
    )
    return PartOutput(snippets={"gpi-scenarios": reading}, blocks=(block(md, reading),), commands=cmds)


PART = Part(
    "gpi-scenarios",
    "GPI on every scenario, far starts",
    compute,
    render,
    "gpi against ipopt per scenario",
    ("gpi-scenarios",),
)
