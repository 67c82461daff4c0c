"""What the parts share: the quick run's length, the scenarios, the seeds, and the suite's family tables.

A family table is computed from a suite's runs (:func:`family_data`: per solver, each family's aggregate,
stalls, the mean cost over a yardstick's on the same runs, the pooled step times) and rendered from those
numbers alone (:func:`family_markdown`).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from mpc.scenario import Scenario, load_scenario

from ..results.core import Context, Data, table

#: a quick run's length (steps) wherever a part shortens its runs
QUICK_STEPS = 30
#: the MPCs guided by GPI (mpc.controllers.guide; registered by the dp plugin)
GUIDED = ("osqp-gpi", "osqp-sqp-gpi", "ipopt-gpi")
#: the trap families: a disc on or beside the path
TRAP_FAMILIES = ("on-path", "field", "gate", "crossing", "waypoints")
TRAP_INSTANCES, TRAP_SEEDS = 5, 10


def bundled(name: str | None) -> Scenario:
    """A bundled scenario (:mod:`mpc.scenarios`, e.g. ``noise_2x.toml`` or ``gpi/s_curve``), None: the default.

    Parameters
    ----------
    name : str or None
        Its name, with or without ``.toml``.

    Returns
    -------
    Scenario
        The scenario.
    """
    return load_scenario(name)


def scenario_flag(name: str | None) -> str:
    """`` --scenario NAME`` for a bundled scenario in the commands shown (nothing for the default).

    Parameters
    ----------
    name : str or None
        The bundled name (``.toml`` dropped).

    Returns
    -------
    str
        The flag's text.
    """
    return "" if name is None else f" --scenario {name.removesuffix('.toml')}"


def default_scenario(ctx: Context) -> Scenario:
    """The default scenario, shortened to :data:`QUICK_STEPS` in a quick run.

    Parameters
    ----------
    ctx : Context
        The run's context.

    Returns
    -------
    Scenario
        The scenario.
    """
    sc = Scenario.default()
    return sc.replace(steps=QUICK_STEPS) if ctx.quick else sc


def steps_flag(ctx: Context) -> str:
    """`` --steps 30`` in a quick run, else nothing (for the commands shown).

    Parameters
    ----------
    ctx : Context
        The run's context.

    Returns
    -------
    str
        The flag's text.
    """
    return f" --steps {QUICK_STEPS}" if ctx.quick else ""


def seed_count(ctx: Context, full: int, quick: int = 1) -> int:
    """The seeds a part runs: ``full``, or ``quick`` in a quick run.

    Parameters
    ----------
    ctx : Context
        The run's context.
    full, quick : int
        The two counts.

    Returns
    -------
    int
        The count.
    """
    return quick if ctx.quick else full


def slim(agg: Mapping[str, Any]) -> dict[str, Any]:
    """The numbers of a :func:`mpc.experiments.aggregate` entry that the tables use.

    Parameters
    ----------
    agg : mapping
        One solver's aggregate.

    Returns
    -------
    dict
        Runs, seeds, means, totals, clearance, step median and p95, oracle ratio.
    """
    return {
        "runs": agg["runs"],
        "seeds": agg["seeds"],
        "final_error": agg["final_error"]["mean"],
        "rms": agg["rms_position_error"]["mean"],
        "cost": agg["closed_loop_cost"]["mean"],
        "cost_std": agg["closed_loop_cost"]["std"],
        "collisions": agg["collisions"]["total"],
        "failures": agg["solver_failures"]["total"],
        "min_clearance": agg["min_clearance"],
        "step_median_ms": agg["step_time_ms"]["median"],
        "step_p95_ms": agg["step_time_ms"]["p95"],
        "oracle_ratio": agg["oracle_ratio"],
    }


def labels(names: Sequence[str]) -> str:
    """Solver or family names comma-separated, as the command line takes them.

    Parameters
    ----------
    names : sequence of str
        The names.

    Returns
    -------
    str
        ``a,b,c``.
    """
    return ",".join(names)


# ----------------------------------------------------------------------------- family tables
def family_cell(a: Mapping[str, Any]) -> str:
    """A suite aggregate as ``runs with a collision (collisions)[, N stalled]``.

    Parameters
    ----------
    a : mapping
        One aggregate of :func:`mpc.suite.report.aggregates`.

    Returns
    -------
    str
        The cell (``n/a`` when no run applied).
    """
    if not a.get("runs"):
        return "n/a"
    stalls = f", {a['stalled_runs']} stalled" if a["stalled_runs"] else ""
    return f"{a['runs_with_collision']} ({a['collisions']}){stalls}"


def cost_over(result: Any, solver: str, yardstick: str, families: Sequence[str]) -> float:
    """Mean closed-loop cost of ``solver`` over ``yardstick``'s on the same runs of ``families``.

    Parameters
    ----------
    result : mpc.suite.runner.SuiteResult
        The suite's runs.
    solver, yardstick : str
        Two of its solver labels.
    families : sequence of str
        The families whose runs count (those where both ran).

    Returns
    -------
    float
        The ratio of the means (nan when no run counts).
    """
    cost: dict[tuple[str, int, int, str], float] = {}
    for r in result.runs:
        if r.result is not None and r.family in families:
            cost[r.family, r.instance, r.seed, r.solver] = r.result.metrics["closed_loop_cost"]
    keys = [k[:3] for k in cost if k[3] == solver and (*k[:3], yardstick) in cost]
    if not keys:
        return float("nan")
    return float(np.mean([cost[(*k, solver)] for k in keys]) / np.mean([cost[(*k, yardstick)] for k in keys]))


def family_data(
    result: Any,
    families: Sequence[str],
    yardstick: str | None,
    cost_families: Sequence[str],
    solvers: Sequence[str] | None = None,
) -> dict[str, Any]:
    """Per solver: each family's aggregate, stalled runs, mean cost per family and over the yardstick's, steps.

    Parameters
    ----------
    result : mpc.suite.runner.SuiteResult
        The suite's runs.
    families : sequence of str
        The families.
    yardstick : str or None
        The solver whose mean cost the others are divided by (None: no ratio).
    cost_families : sequence of str
        The families that ratio is taken over.
    solvers : sequence of str, optional
        The solvers (default: every solver of the result).

    Returns
    -------
    dict
        Per solver: ``families`` (aggregates), ``runs_with_collision``, ``collisions``, ``stalled_runs``,
        ``runs``, ``mean_cost`` (per family), ``cost_over_yardstick``, ``step_ms`` (pooled median, p99).
    """
    from mpc.suite import report

    aggs = report.aggregates(result)
    data = {}
    for s in solvers or result.solvers:
        overall = aggs[report.OVERALL][s]
        runs = [r for r in result.runs if r.solver == s and r.result is not None]
        costs = {
            f: float(np.mean([r.result.metrics["closed_loop_cost"] for r in runs if r.family == f]))
            if any(r.family == f for r in runs)
            else float("nan")
            for f in families
        }
        data[s] = {
            "families": {f: aggs[f][s] for f in families},
            "runs_with_collision": overall.get("runs_with_collision", 0),
            "collisions": overall.get("collisions", 0),
            "stalled_runs": overall.get("stalled_runs", 0),
            "runs": overall.get("runs", 0),
            "mean_cost": costs,
            "cost_over_yardstick": cost_over(result, s, yardstick, cost_families) if yardstick else float("nan"),
            "step_ms": overall.get("step_ms", {"median": float("nan"), "p99": float("nan")}),
        }
    return data


def family_markdown(
    data: Mapping[str, Data], families: Sequence[str], yardstick: str | None, cost_families: Sequence[str]
) -> str:
    """:func:`family_data`'s numbers as a table: a row per solver, a column per family (with the mean cost when
    there is no yardstick), stalled runs, the cost over the yardstick's, the step median / p99.

    Parameters
    ----------
    data : mapping
        :func:`family_data`'s result (its rows in order).
    families : sequence of str
        The columns.
    yardstick : str or None
        The yardstick (None: the mean cost in each cell, no ratio column).
    cost_families : sequence of str
        The families the ratio is over (the column's title).

    Returns
    -------
    str
        The markdown table.
    """
    rows = []
    for s, d in data.items():
        cells = [
            family_cell(d["families"][f])
            + ("" if yardstick else f" · {d['mean_cost'][f]:.1f}" if d["families"][f].get("runs") else "")
            for f in families
        ]
        step = d["step_ms"]
        rows.append(
            [
                s,
                *cells,
                d["stalled_runs"],
                *([f"{d['cost_over_yardstick']:.3f}"] if yardstick else []),
                f"{step['median']:.2f} / {step['p99']:.1f}",
            ]
        )
    head = [
        "solver",
        *families,
        "stalled runs",
        *([f"cost / {yardstick}'s ({', '.join(cost_families)})"] if yardstick else []),
        "step median / p99 [ms]",
    ]
    return table(head, rows)
