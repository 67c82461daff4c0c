"""Compare controllers honestly: every solver on the same seeds, so on the same noise.

:func:`compare` runs each solver on every seed (:func:`mpc.experiments.runner.execute`)
and returns a :class:`ComparisonResult`, which aggregates the runs per variant and
writes (:mod:`mpc.experiments.report`)

- ``compare.json``: ``runs`` (every run's ``summary.json`` object, plus its
  ``label``) and ``solvers`` (the aggregate per variant);
- ``compare.md`` and ``compare.csv``: the aggregate table;
- figures: ``trajectories.png``, ``position_error.png``, ``step_times.png``, ``tradeoff.png``.

Aggregates over the ``n`` seeds of a variant: for each of :data:`METRICS` the mean
``m = sum(x_i) / n`` and the sample standard deviation
``s = sqrt(sum((x_i - m)^2) / (n - 1))`` (``0`` for one seed), with min and max; the
step time's median and 95th percentile over all steps of all seeds (pooled); the
worst clearance.  Without noise every seed is the same run, so one is run, and
``closed_loop_cost / oracle cost`` is reported (:mod:`mpc.oracle`).

Among moving agents (a scenario with ``[[agents]]`` or ``[crowd]``) each aggregate also holds ``agents``
(:func:`mpc.experiments.agents.agent_aggregate`: runs with an agent collision, contacts while moving per run, the
least gap, ...) and, with ``agent_free`` (the default there), every variant runs a second time on the same seeds
with the agents taken out, so the aggregate has the cost's ratio to the agent-free runs
(``agents.cost_vs_agent_free``) and each run's record its ``agent_free_cost``.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from ..errors import OptionError
from ..metrics import step_time_stats
from ..scenario import Scenario
from ..simulate import RunResult
from . import report
from .agents import AGENT_FREE, agent_aggregate, agent_free, wants_agent_free
from .runner import (
    DEFAULT_SEEDS,
    RunSettings,
    Variant,
    execute,
    option_names,
    seed_range,
    solver_specs,
    variant_options,
)

if TYPE_CHECKING:
    from ..oracle import OracleResult

#: per-run metrics aggregated over seeds (mean, std)
METRICS = ("final_error", "rms_position_error", "closed_loop_cost", "collisions", "solver_failures")


def _mean_std(values: Sequence[float]) -> dict[str, float]:
    v = np.asarray(values, dtype=float)
    return {
        "mean": float(v.mean()),
        "std": float(v.std(ddof=1)) if v.size > 1 else 0.0,
        "min": float(v.min()),
        "max": float(v.max()),
    }


def aggregate(
    runs: Sequence[RunResult], oracle_cost: float | None = None, free: Sequence[RunResult] | None = None
) -> dict[str, Any]:
    """Mean/std over seeds of :data:`METRICS`, pooled step-time median and p95, worst clearance; among agents their
    figures (``agents``: :func:`~mpc.experiments.agents.agent_aggregate`, with ``free``, the runs' agent-free
    twins in the same seed order, the cost's ratio to them)."""
    summaries = [r.summary() for r in runs]
    agg: dict[str, Any] = {"solver": runs[0].solver, "runs": len(runs), "seeds": [r.seed for r in runs]}
    agg.update({key: _mean_std([s[key] for s in summaries]) for key in METRICS})
    agg["collisions"]["total"] = int(sum(s["collisions"] for s in summaries))
    agg["solver_failures"]["total"] = int(sum(s["solver_failures"] for s in summaries))
    agg["step_time_ms"] = step_time_stats(np.concatenate([r.step_ms for r in runs]))
    agg["min_clearance"] = float(min(s["min_clearance"] for s in summaries))
    agg["oracle_ratio"] = agg["closed_loop_cost"]["mean"] / oracle_cost if oracle_cost else None
    free_costs = [r.metrics["closed_loop_cost"] for r in free] if free else None
    agents = agent_aggregate(summaries, free_costs)
    if agents:
        agg["agents"] = agents
    return agg


@dataclass
class ComparisonResult:
    """Runs per variant (label), their aggregates, and the oracle when there is one."""

    variants: list[Variant]
    """What ran, in table order."""
    seeds: list[int]
    """The seeds every variant ran on."""
    noise: bool
    """Whether the runs had motion noise."""
    runs: dict[str, list[RunResult]]
    """The runs of each variant (by label), in seed order."""
    oracle: OracleResult | None = None
    """The whole-run optimum, when it was solved (noise-free comparisons)."""
    oracle_costs: dict[str, float] = field(default_factory=dict)
    """The oracle cost each variant's cost is divided by (per label: sweeps change the problem)."""
    kind: str = "compare"
    """The file stem of the written tables (``compare.json``, ...)."""
    agent_free_runs: dict[str, list[RunResult]] = field(default_factory=dict)
    """Per label, the runs on the scenario without its agents (the same seeds), where they were run."""

    @cached_property
    def solvers(self) -> dict[str, dict[str, Any]]:
        """Aggregate per label (``params`` holds a sweep point's grid values)."""
        out = {}
        for v in self.variants:
            agg = aggregate(self.runs[v.label], self.oracle_costs.get(v.label), self.agent_free_runs.get(v.label))
            out[v.label] = {"label": v.label, **agg, "params": dict(v.params), "options": dict(v.options)}
        return out

    def to_dict(self) -> dict[str, Any]:
        """The ``KIND.json`` object."""
        runs = []
        for label, rs in self.runs.items():
            free = self.agent_free_runs.get(label)
            for i, r in enumerate(rs):
                extra = {"agent_free_cost": free[i].metrics["closed_loop_cost"]} if free else {}
                runs.append({"label": label, **r.summary(), **extra})
        d = {
            "kind": self.kind,
            "scenario": self.variants[0].scenario.to_dict(),
            "seeds": self.seeds,
            "noise": self.noise,
            "solvers": self.solvers,
            "runs": runs,
        }
        if self.oracle_costs:
            d["oracle_costs"] = self.oracle_costs
        if self.oracle is not None:
            s = self.oracle.summary()
            keys = ("ipopt_status", "iterations", "closed_loop_cost", "rms_position_error", "final_error", "slack")
            d["oracle"] = {k: s[k] for k in keys}
        return d

    def rows(self) -> list[dict[str, Any]]:
        """One flat row per variant (for the CSV table)."""
        rows = []
        for label, a in self.solvers.items():
            row = {"label": label, "solver": a["solver"], **a["params"], "runs": a["runs"]}
            for key in METRICS:
                row[f"{key}_mean"], row[f"{key}_std"] = a[key]["mean"], a[key]["std"]
            row.update(
                step_ms_median=a["step_time_ms"]["median"],
                step_ms_p95=a["step_time_ms"]["p95"],
                min_clearance=a["min_clearance"],
                oracle_ratio=a["oracle_ratio"],
            )
            row.update(a.get("agents", {}))
            rows.append(row)
        return rows

    def markdown(self) -> str:
        """The aggregate table in markdown, with a note on what the numbers are."""
        return report.markdown_table(self.solvers, self.seeds, self.noise, self.oracle)

    def csv_text(self) -> str:
        """The aggregate table as CSV (one row per variant)."""
        return report.csv_table(self.rows())

    def write(self, out_dir: str | Path, plot: bool = True) -> dict[str, Path]:
        """``KIND.json``, ``KIND.md``, ``KIND.csv`` and (``plot``) the figures, each written atomically."""
        out = Path(out_dir)
        files = report.write_tables(out, self.kind, self.to_dict(), self.markdown(), self.csv_text())
        if plot:
            title = f"{len(self.seeds)} seed(s) per solver{'' if self.noise else ', no noise'}"
            oracle_cost = None if self.oracle is None else self.oracle.cost
            files.update(report.write_figures(self.runs, self.solvers, out, title, oracle_cost))
        return files


def compare(
    scenario: Scenario,
    solvers: str | Sequence[str],
    seeds: int | Sequence[int] = DEFAULT_SEEDS,
    *,
    noise: bool = True,
    options: Mapping[str, Mapping[str, Any]] | None = None,
    max_step_ms: float | None = None,
    workers: int = 1,
    dask: str | None = None,
    progress: bool | None = False,
    oracle: bool | None = None,
    agent_free_runs: bool | None = None,
) -> ComparisonResult:
    """Run ``solvers`` on ``scenario`` for every seed, every solver on the same noise.

    Everything (solver names, options, seeds) is checked before anything runs.

    Parameters
    ----------
    scenario
        The problem every solver runs on.
    solvers
        Names, patterns or variants with options, as text (``"osqp,osqp[terminal=gpi]"``) or a list
        (:func:`~mpc.experiments.runner.solver_specs`); each is labelled by its text.
    seeds
        A count ``n`` (the seeds ``s0 .. s0 + n - 1`` from the scenario's seed ``s0``) or a list of
        seeds.
    noise
        ``False`` runs without motion noise: then every seed is the same run, so one is run.
    options
        Per label, keyword options for its controller; a variant's own bracketed options win.
    max_step_ms
        Each step's deadline in milliseconds (:func:`mpc.simulate.simulate`).
    workers
        Local worker processes (1: serially).
    dask
        A Dask scheduler's address (``tcp://host:port``, or ``"local"`` to start one); the numbers are
        the same serially, on processes and on Dask.
    progress
        Show a progress bar (``None``: on a terminal only).
    oracle
        Solve the noise-free whole-run optimum and divide each cost by it; ``None``: when there is
        no noise.
    agent_free_runs
        Also run every variant on the seeds with the scenario's agents taken out, for the cost's ratio to
        those runs (the module docstring); ``None``: where the scenario has agents.  It doubles the runs.

    Returns
    -------
    ComparisonResult
        The runs per label and their aggregates; :meth:`ComparisonResult.write` writes
        ``compare.json``, ``compare.md``, ``compare.csv`` and the figures.

    Raises
    ------
    OptionError
        An unknown option, or options given for a label that is not among the solvers.
    UnknownSolverError
        A solver that is not registered or cannot be loaded.
    """
    specs = solver_specs(solvers)
    for spec in specs:
        option_names(spec.solver)  # every solver loads before anything runs
    options = options or {}
    labels = [spec.label for spec in specs]
    for name in options:
        if name not in labels:
            raise OptionError(f"options given for '{name}', which is not among the solvers {', '.join(labels)}")
    seed_list = seed_range(scenario, seeds, noise)
    variants = [Variant(sp.label, sp.solver, scenario, variant_options(sp, options.get(sp.label))) for sp in specs]
    settings = RunSettings(noise=noise, max_step_ms=max_step_ms)
    twins = []
    if wants_agent_free(scenario, agent_free_runs):
        free = agent_free(scenario)
        twins = [Variant(v.label + AGENT_FREE, v.solver, free, v.options) for v in variants]
    runs = execute(variants + twins, seed_list, settings, workers=workers, dask=dask, progress=progress, desc="compare")
    free_runs = {v.label: runs.pop(v.label + AGENT_FREE) for v in variants if v.label + AGENT_FREE in runs}
    result = ComparisonResult(variants=variants, seeds=seed_list, noise=noise, runs=runs, agent_free_runs=free_runs)
    if oracle if oracle is not None else not noise:
        from ..oracle import solve_oracle  # casadi: imported only when an oracle is asked for

        result.oracle = solve_oracle(scenario)
        result.oracle_costs = dict.fromkeys((v.label for v in variants), result.oracle.cost)
    return result
