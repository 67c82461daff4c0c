"""The suite's leaderboard: per-run records, per solver x family aggregates, and the files.

Per run (``suite.json``'s ``records``): family, instance, seed, solver (the variant's
label, ``ipopt[terminal=gpi]``), status (``ok`` or ``n/a`` with the reason), every
``summary.json`` metric (its ``solver``, the registered name, as ``controller``), and

- ``stalled``: the position error ``||p_k - r_k||`` (``k = 1..N``) exceeds
  :data:`STALL_ERROR` (1 m) on more than :data:`STALL_FRACTION` (10 %) of the steps
  (``stall_fraction`` is that share);
- ``cost_ratio``: the run's closed-loop cost over the lowest cost any solver
  reached on the same (family, instance, seed), so 1 is the best of the field;
- ``step_ms_p99``: the 99th percentile of its step times.

Among moving agents (the ``crowd``, ``patrol`` and ``head-on`` families) a record also has the agent metrics
(``summary.json``'s) and, where the agent-free twin ran, ``agent_free_cost`` and ``cost_vs_agent_free`` (the run's
cost over its twin's); the aggregate then has ``agents``
(:func:`mpc.experiments.agents.agent_aggregate`), and the tables a column of runs with an agent collision.

Per solver and family (and over all families): runs, runs not applicable,
runs with a collision, collisions (steps outside the free space, summed),
stalled runs, solver failures (failed steps, summed, and runs with one), the
cost ratio's median and 90th percentile over runs, and the step time's median
and 99th percentile pooled over every step of every run.

Files: ``suite.json``, ``suite.md`` (one table per family and one overall),
``suite.csv`` (the aggregates, one row per family and solver, family ``all``
for the overall rows) and ``suite.png`` (one thumbnail per instance: obstacles,
reference, each solver's path on the instance's first seed, collisions marked).
"""

from __future__ import annotations

import csv
import io as _io
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from mpc.experiments.agents import agent_aggregate
from mpc.experiments.report import AGENT_HEAD, agent_cells
from mpc.io import atomic_write, atomic_write_text, to_json
from mpc.metrics import position_errors
from mpc.simulate import RunResult

from .runner import SuiteResult, SuiteRun

STALL_ERROR = 1.0  # m
STALL_FRACTION = 0.1  # share of the steps
OVERALL = "all"


def stall_fraction(run: SuiteRun | RunResult) -> float:
    """Share of steps ``k = 1..N`` whose position error exceeds :data:`STALL_ERROR` (of a suite run, or of
    one simulation's result)."""
    r = run.outcome if isinstance(run, SuiteRun) else run
    return float(np.mean(position_errors(r.states, r.references)[1:] > STALL_ERROR))


def best_costs(result: SuiteResult) -> dict[tuple[str, int, int], float]:
    """Lowest closed-loop cost over the applicable solvers, per (family, instance, seed)."""
    best: dict[tuple[str, int, int], float] = {}
    for run in result.runs:
        if run.applicable:
            key = (run.family, run.instance, run.seed)
            best[key] = min(best.get(key, np.inf), run.outcome.metrics["closed_loop_cost"])
    return best


def records(result: SuiteResult) -> list[dict[str, Any]]:
    """One record per (family, instance, seed, solver), in the suite's order."""
    best = best_costs(result)
    out = []
    for run in result.runs:
        rec: dict[str, Any] = {"family": run.family, "instance": run.instance, "seed": run.seed, "solver": run.solver}
        if not run.applicable:
            rec.update(status="n/a", reason=run.reason)
        else:
            s = run.outcome.summary()
            s["controller"] = s.pop("solver")  # the registered name; ``solver`` is the variant's label
            frac = stall_fraction(run)
            rec.update(
                status="ok",
                **s,
                stalled=bool(frac > STALL_FRACTION),
                stall_fraction=frac,
                cost_ratio=s["closed_loop_cost"] / best[run.family, run.instance, run.seed],
                step_ms_p99=float(np.percentile(run.outcome.step_ms, 99)),
            )
            if run.agent_free is not None:
                free = run.agent_free.metrics["closed_loop_cost"]
                rec.update(agent_free_cost=free, cost_vs_agent_free=s["closed_loop_cost"] / free if free else None)
        out.append(rec)
    return out


def aggregate(recs: Sequence[dict[str, Any]], runs: Sequence[SuiteRun]) -> dict[str, Any]:
    """The leaderboard figures of one solver on a set of records (``runs``: the same, for step times)."""
    ok = [r for r in recs if r["status"] == "ok"]
    agg: dict[str, Any] = {"runs": len(ok), "not_applicable": len(recs) - len(ok)}
    if not ok:
        return agg
    ratio = np.array([r["cost_ratio"] for r in ok])
    steps = np.concatenate([r.outcome.step_ms for r in runs if r.applicable])
    agg.update(
        runs_with_collision=sum(r["collisions"] > 0 for r in ok),
        collisions=sum(r["collisions"] for r in ok),
        stalled_runs=sum(r["stalled"] for r in ok),
        solver_failures=sum(r["solver_failures"] for r in ok),
        runs_with_failure=sum(r["solver_failures"] > 0 for r in ok),
        cost_ratio={"median": float(np.median(ratio)), "p90": float(np.percentile(ratio, 90))},
        step_ms={"median": float(np.median(steps)), "p99": float(np.percentile(steps, 99))},
    )
    with_agents = [r for r in ok if "agent_collisions" in r]
    if with_agents:
        free = [r.get("agent_free_cost") for r in with_agents]
        costs = [float(c) for c in free if c is not None]
        agg["agents"] = agent_aggregate(with_agents, costs if len(costs) == len(free) else None)
    return agg


def aggregates(result: SuiteResult, recs: Sequence[dict[str, Any]] | None = None) -> dict[str, dict[str, dict]]:
    """``{family or 'all': {solver: aggregate}}``."""
    recs = records(result) if recs is None else recs
    out: dict[str, dict[str, dict]] = {}
    for fam in [*result.families, OVERALL]:
        out[fam] = {}
        for s in result.solvers:
            pick = [i for i, r in enumerate(recs) if r["solver"] == s and fam in (OVERALL, r["family"])]
            out[fam][s] = aggregate([recs[i] for i in pick], [result.runs[i] for i in pick])
    return out


# ----------------------------------------------------------------------------- tables
COLUMNS = (
    "runs",
    "n/a",
    "runs with a collision",
    "collisions",
    "stalled runs",
    "failures (runs)",
    "cost / best: median",
    "p90",
    "step median [ms]",
    "step p99 [ms]",
)


def cells(a: Mapping[str, Any]) -> list[str]:
    """The leaderboard's cells of one aggregate, in :data:`COLUMNS`' order ("n/a" where nothing ran)."""
    if not a.get("runs"):
        return ["0", str(a.get("not_applicable", 0))] + ["n/a"] * (len(COLUMNS) - 2)
    return [
        str(a["runs"]),
        str(a["not_applicable"]),
        str(a["runs_with_collision"]),
        str(a["collisions"]),
        str(a["stalled_runs"]),
        f"{a['solver_failures']} ({a['runs_with_failure']})",
        f"{a['cost_ratio']['median']:.3f}",
        f"{a['cost_ratio']['p90']:.3f}",
        f"{a['step_ms']['median']:.3f}",
        f"{a['step_ms']['p99']:.3f}",
    ]


def _table(rows: dict[str, dict[str, Any]]) -> list[str]:
    agents = any("agents" in a for a in rows.values())
    head = [*COLUMNS, *(AGENT_HEAD if agents else [])]
    lines = ["| solver | " + " | ".join(head) + " |", "|" + "---|" * (len(head) + 1)]
    return lines + [
        f"| {s} | " + " | ".join(cells(a) + (agent_cells(a.get("agents", {})) if agents else [])) + " |"
        for s, a in rows.items()
    ]


def markdown(result: SuiteResult, aggs: dict[str, dict[str, dict]] | None = None) -> str:
    """The leaderboard: the overall table first, then one per family."""
    aggs = aggregates(result) if aggs is None else aggs
    last = result.first_seed + result.instances * result.seeds - 1
    lines = [
        f"# Scenario suite: {', '.join(result.solvers)}",
        "",
        f"{len(result.families)} families x {result.instances} instances x {result.seeds} seeds "
        f"(seeds {result.first_seed}..{last}, {result.seeds} per instance)"
        + (f", {result.steps} steps each" if result.steps else "")
        + ". "
        f"A run is stalled when its position error exceeds {STALL_ERROR:g} m on more than "
        f"{STALL_FRACTION:.0%} of its steps; cost / best is its closed-loop cost over the lowest any solver "
        "reached on the same instance and seed; failures: failed solver steps (runs with one); step "
        "times pooled over all steps; n/a: runs of a solver that does not apply to the scenario.",
        "",
        "## All families",
        "",
        *_table(aggs[OVERALL]),
    ]
    for fam in result.families:
        lines += ["", f"## {fam}", "", *_table(aggs[fam])]
    return "\n".join(lines) + "\n"


#: the agent figures suite.csv has where any run had agents
AGENT_CSV = [
    "runs_with_agent_collision",
    "runs_with_moving_contact",
    "agent_contacts_moving_per_run",
    "runs_with_mover_collision",
    "min_agent_distance",
    "cost_vs_agent_free",
]


def csv_text(aggs: dict[str, dict[str, dict]]) -> str:
    cols = [
        "family",
        "solver",
        "runs",
        "not_applicable",
        "runs_with_collision",
        "collisions",
        "stalled_runs",
        "solver_failures",
        "runs_with_failure",
        "cost_ratio_median",
        "cost_ratio_p90",
        "step_ms_median",
        "step_ms_p99",
    ]
    if any("agents" in a for by_solver in aggs.values() for a in by_solver.values()):
        cols += AGENT_CSV
    buf = _io.StringIO()
    w = csv.DictWriter(buf, fieldnames=cols, lineterminator="\n")
    w.writeheader()
    for fam, by_solver in aggs.items():
        for s, a in by_solver.items():
            row = {k: a.get(k, "") for k in cols}
            row.update(family=fam, solver=s)
            for key in ("cost_ratio", "step_ms"):
                for stat, v in a.get(key, {}).items():
                    row[f"{key}_{stat}"] = v
            row.update({k: v for k, v in a.get("agents", {}).items() if k in AGENT_CSV})
            w.writerow(row)
    return buf.getvalue()


def to_dict(result: SuiteResult, recs: Sequence[dict[str, Any]], aggs: dict[str, dict[str, dict]]) -> dict[str, Any]:
    return {
        "kind": "suite",
        "solvers": result.solvers,
        "families": result.families,
        "instances": result.instances,
        "seeds_per_instance": result.seeds,
        "first_seed": result.first_seed,
        "steps": result.steps,
        "stall": {"position_error_m": STALL_ERROR, "fraction_of_steps": STALL_FRACTION},
        "aggregates": aggs,
        "records": list(recs),
    }


# ----------------------------------------------------------------------------- figure
def write_figure(result: SuiteResult, path: Path) -> Path:
    """One thumbnail per (family, instance): scene, each solver's path on the first seed, collisions circled."""
    from matplotlib.figure import Figure
    from matplotlib.lines import Line2D

    from mpc.plots import draw_run, draw_scene

    colors = {s: f"C{i % 10}" for i, s in enumerate(result.solvers)}
    first: dict[tuple[str, int, str], SuiteRun] = {}
    for run in result.runs:
        first.setdefault((run.family, run.instance, run.solver), run)
    nrow, ncol = len(result.families), result.instances
    fig = Figure(figsize=(2.1 * ncol, 2.2 * nrow + 0.4))
    axes = np.asarray(fig.subplots(nrow, ncol, squeeze=False))
    for r, fam in enumerate(result.families):
        for i in range(ncol):
            ax = axes[r, i]
            case = next(c for c in result.cases if c.family == fam and c.instance == i)
            draw_scene(ax, case.scenario)
            marks = []
            for s in result.solvers:
                run = first[fam, i, s]
                if run.applicable:
                    draw_run(ax, run.outcome, color=colors[s], headings=False)
                    hits = run.outcome.metrics["collisions"]
                    marks.append(f"{s} {hits}" if hits else "")
                else:
                    marks.append(f"{s} n/a")
            ax.set_title(f"{case.scenario.name}  seed {run.seed}", fontsize=7)
            ax.set_xlabel(", ".join(m for m in marks if m), fontsize=6)
            ax.set_ylabel("")
            ax.tick_params(labelsize=5)
    handles = [Line2D([], [], color=c, lw=1.5, label=s) for s, c in colors.items()]
    handles.append(Line2D([], [], ls="none", marker="o", mfc="none", mec="red", label="collision"))
    per_row = max(1, min(len(handles), int(fig.get_figwidth() / 1.9)))  # variant labels are long
    rows = -(-len(handles) // per_row)
    fig.set_figheight(fig.get_figheight() + 0.2 * (rows - 1))
    fig.legend(handles=handles, loc="upper center", ncol=per_row, fontsize=7, frameon=False)
    fig.tight_layout(rect=(0, 0, 1, 1 - (0.2 + 0.2 * rows) / fig.get_figheight()))
    return atomic_write(path, lambda p: fig.savefig(p, format="png", dpi=90))


def write(result: SuiteResult, out_dir: str | Path, plot: bool = True) -> dict[str, Path]:
    """``suite.json``, ``suite.md``, ``suite.csv`` and (``plot``) ``suite.png``, each written atomically."""
    out = Path(out_dir)
    recs = records(result)
    aggs = aggregates(result, recs)
    files = {
        "json": atomic_write_text(out / "suite.json", to_json(to_dict(result, recs, aggs))),
        "md": atomic_write_text(out / "suite.md", markdown(result, aggs)),
        "csv": atomic_write_text(out / "suite.csv", csv_text(aggs)),
    }
    if plot:
        files["figure"] = write_figure(result, out / "suite.png")
    return files
