"""Parameter sweeps: one solver over the cartesian product of grid axes, run in parallel.

Axes (a mapping ``{axis: [values]}``; on the command line ``--grid KEY=V1,V2,...``):

- cost keys ``Q``, ``q``, ``R``, ``gamma``, ``horizon`` (alias ``T``);
- ``margin`` (the obstacles' safety margin) and ``steps``;
- ``solver`` (several registered solvers or variants, ``ipopt[terminal=gpi]``, on the same grid);
- any option of the solver's controller (e.g. ``max_iter``, ``sqp_iters``).

The points are the product ``A_1 x ... x A_n`` of the axes' values, in the order
given.  Every point runs every seed, on local processes or a Dask cluster
(:func:`mpc.experiments.runner.execute`); the result is a :class:`SweepResult`,
written as ``sweep.json`` / ``sweep.md`` / ``sweep.csv`` with the comparison figures,
plus ``heatmap.png`` for two-axis grids.
"""

from __future__ import annotations

import itertools
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import ExperimentError, OptionError
from ..scenario import Scenario
from . import report
from .compare import ComparisonResult
from .runner import (
    DEFAULT_SEEDS,
    RunSettings,
    Variant,
    execute,
    option_names,
    resolve_solvers,
    seed_range,
    solver_spec,
)

COST_AXES = ("Q", "q", "R", "gamma", "horizon")
SCENARIO_AXES = {"margin": "safety_margin", "safety_margin": "safety_margin", "steps": "steps"}
ALIASES = {"T": "horizon"}
#: the heatmap's panels: (metric, statistic, title)
HEATMAP_PANELS = (
    ("final_error", "mean", "final_error (mean)"),
    ("closed_loop_cost", "mean", "closed-loop cost (mean)"),
    ("step_time_ms", "median", "step time median [ms]"),
)


def point_variant(base: Scenario, solver: str, options: Mapping[str, Any], params: Mapping[str, Any]) -> Variant:
    """The variant of one grid point (validated: scenario values, option names)."""
    spec = solver_spec(str(params.get("solver", solver)))
    solver = spec.label
    known = option_names(spec.solver)
    cost: dict[str, Any] = {}
    changes: dict[str, Any] = {}
    opts = {**dict(options), **dict(spec.options)}  # the variant's bracketed options, then the grid's
    for key, value in params.items():
        k = ALIASES.get(key, key)
        if k == "solver":
            continue
        if k in COST_AXES:
            cost[k] = value
        elif k in SCENARIO_AXES:
            changes[SCENARIO_AXES[k]] = value
        elif k in known:
            opts[k] = value
        else:
            axes = [*COST_AXES, "T", "margin", "steps", "solver", *sorted(known)]
            raise ExperimentError(
                f"--grid {key}: not a cost key, scenario key or option of '{solver}'; axes: {', '.join(axes)}"
            )
    unknown = set(options) - set(known)
    if unknown:
        raise OptionError(
            f"option(s) {', '.join(sorted(unknown))} not known to '{solver}'; known: {', '.join(known) or 'none'}"
        )
    if cost:
        changes["cost"] = cost
    scenario = base.replace(**changes) if changes else base
    label = " ".join(f"{k}={v}" for k, v in params.items())
    return Variant(
        label=label,
        solver=spec.solver,
        scenario=scenario,
        options=tuple(sorted(opts.items())),
        params=tuple(params.items()),
    )


@dataclass
class SweepResult(ComparisonResult):
    """A :class:`~mpc.experiments.compare.ComparisonResult` over grid points, with the grid."""

    grid: dict[str, list[Any]] = field(default_factory=dict)
    """The axes and their values, in the order the points were formed."""
    kind: str = "sweep"
    solver: str = ""
    """The swept solver's label (``ipopt[terminal=gpi]``), when ``solver`` is not an axis."""

    @cached_property
    def solvers(self) -> dict[str, dict[str, Any]]:
        """As :attr:`ComparisonResult.solvers`, each ``solver`` the variant's text (``ipopt[terminal=gpi]``)."""
        out = ComparisonResult.solvers.func(self)  # type: ignore[attr-defined]
        for a in out.values():
            a["solver"] = str(a["params"].get("solver", self.solver or a["solver"]))
        return out

    def to_dict(self) -> dict[str, Any]:
        return {"grid": self.grid, **super().to_dict()}

    def write(self, out_dir: str | Path, plot: bool = True) -> dict[str, Path]:
        """As :meth:`ComparisonResult.write`, plus ``heatmap.png`` for a two-axis grid."""
        files = super().write(out_dir, plot=plot)
        if plot and len(self.grid) == 2:
            (ka, va), (kb, vb) = self.grid.items()
            panels = [(title, self.table(metric, stat)) for metric, stat, title in HEATMAP_PANELS]
            solver = self.solver if "solver" not in self.grid else ""
            title = f"{solver} sweep, {len(self.seeds)} seed(s)"
            files["heatmap"] = report.write_heatmap(((ka, va), (kb, vb)), panels, title, Path(out_dir) / "heatmap.png")
        return files

    def table(self, metric: str = "final_error", stat: str = "mean") -> np.ndarray:
        """A two-axis grid's aggregate as a matrix: rows the first axis's values, columns the second's."""
        va, vb = self.grid.values()
        by_params = {tuple(a["params"].values()): a for a in self.solvers.values()}
        return np.array([[_stat(by_params[(x, y)], metric, stat) for y in vb] for x in va])


def _stat(agg: Mapping[str, Any], metric: str, stat: str) -> float:
    if metric == "step_time_ms":
        return float(agg["step_time_ms"][stat if stat in ("median", "p95", "max") else "median"])
    return float(agg[metric][stat])


def sweep(
    scenario: Scenario,
    solver: str,
    grid: Mapping[str, Sequence[Any]],
    seeds: int | Sequence[int] = DEFAULT_SEEDS,
    *,
    noise: bool = True,
    options: Mapping[str, Any] | None = None,
    max_step_ms: float | None = None,
    workers: int = 1,
    dask: str | None = None,
    progress: bool | None = False,
    oracle: bool | None = None,
) -> SweepResult:
    """Run ``solver`` at every point of ``grid`` on every seed.

    The points are the cartesian product of the axes' values, in the order given.  Everything
    (solver, axes, every point's scenario and options) is validated before anything runs.

    Parameters
    ----------
    scenario
        The problem each point changes.
    solver
        A registered solver or a variant (``ipopt[terminal=gpi]``,
        :func:`~mpc.experiments.runner.solver_specs`); its bracketed options sit under the grid's.
        Ignored where ``grid`` has a ``solver`` axis.
    grid
        ``{axis: [values]}``.  Axes: the cost keys ``Q``, ``q``, ``R``, ``gamma``, ``horizon`` (or
        ``T``); ``margin`` (the safety margin) and ``steps``; ``solver`` (solvers or variants); any
        option of the solver's controller.
    seeds
        A count (from the scenario's seed) or a list of seeds; every point runs every seed.
    noise
        ``False`` runs without motion noise (one seed).
    options
        Keyword options for the controller at every point; the variant's and the grid's win.
    max_step_ms
        Each step's deadline in milliseconds.
    workers
        Local worker processes.
    dask
        A Dask scheduler's address, or ``"local"``.
    progress
        Show a progress bar (``None``: on a terminal only).
    oracle
        Divide each point's cost by its own noise-free optimum (its weights define the problem);
        ``None``: when there is no noise.

    Returns
    -------
    SweepResult
        The runs and aggregates per point, labelled ``"KEY=VALUE ..."``; :meth:`SweepResult.write`
        writes ``sweep.json``, ``sweep.md``, ``sweep.csv``, the figures and, for two axes,
        ``heatmap.png``.

    Raises
    ------
    ExperimentError
        No axis, an axis without values, or an axis that is neither a scenario key nor an option.
    OptionError
        An option the solver does not know, or a value it refuses.
    """
    if not grid:
        raise ExperimentError("grid: give at least one axis")
    axes = {k: list(v) for k, v in grid.items()}
    for axis, values in axes.items():
        if not values:
            raise ExperimentError(f"grid axis {axis}: no values")
    if "solver" in axes:
        axes["solver"] = list(resolve_solvers(axes["solver"]))
    else:
        solver = solver_spec(solver).label
    variants = [
        point_variant(scenario, solver, options or {}, dict(zip(axes, point, strict=True)))
        for point in itertools.product(*axes.values())
    ]
    seed_list = seed_range(scenario, seeds, noise)
    settings = RunSettings(noise=noise, max_step_ms=max_step_ms)
    runs = execute(variants, seed_list, settings, workers=workers, dask=dask, progress=progress, desc="sweep")
    result = SweepResult(
        variants=variants, seeds=seed_list, noise=noise, runs=runs, grid=axes, solver="" if "solver" in axes else solver
    )
    if oracle if oracle is not None else not noise:
        from ..oracle import solve_oracle  # casadi: imported only when an oracle is asked for

        cache: dict[str, float] = {}
        for v in variants:  # the oracle does not depend on the horizon or the controller's options
            key = v.scenario.replace(cost={"horizon": 1}).fingerprint()
            if key not in cache:
                cache[key] = solve_oracle(v.scenario).cost
            result.oracle_costs[v.label] = cache[key]
    return result
