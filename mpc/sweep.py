"""Parameter sweeps: one solver over the cartesian product of grid axes, run in parallel.

Axes (``--grid KEY=V1,V2,...``):

- cost keys ``Q``, ``q``, ``R``, ``gamma``, ``horizon`` (alias ``T``);
- ``margin`` (the obstacles' safety margin) and ``steps``;
- ``solver`` (several registered solvers on the same grid);
- any option of the solver's controller (e.g. ``max_iter``, ``sqp_iters``).

Every point runs every seed, on local processes or a Dask cluster
(:func:`mpc.compare.execute`); the result is a :class:`SweepResult`, written as
``sweep.json`` / ``sweep.md`` / ``sweep.csv`` with the comparison figures, plus
``heatmap.png`` for two-axis grids.
"""
from __future__ import annotations

import itertools
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

from .cli import UsageError, parse_value
from .compare import (DEFAULT_SEEDS, ComparisonResult, RunSettings, Variant, _save, controller_class, execute,
                      resolve_solvers, seed_range)
from .scenario import Scenario

COST_AXES = ("Q", "q", "R", "gamma", "horizon")
SCENARIO_AXES = {"margin": "safety_margin", "safety_margin": "safety_margin", "steps": "steps"}
ALIASES = {"T": "horizon"}


def parse_grid(items: Sequence[str]) -> dict[str, list[Any]]:
    """``["Q=10,20", "horizon=5,10"]`` -> ``{"Q": [10, 20], "horizon": [5, 10]}``."""
    grid: dict[str, list[Any]] = {}
    for item in items:
        key, sep, values = item.partition("=")
        key = key.strip().replace("-", "_")
        vals = [v.strip() for v in values.split(",") if v.strip()]
        if not sep or not key or not vals:
            raise UsageError(f"--grid {item!r}: expected KEY=V1,V2,..., e.g. --grid Q=10,20,30")
        if key in grid:
            raise UsageError(f"--grid {key}: given twice; list all its values in one --grid {key}=...")
        grid[key] = [v if key == "solver" else parse_value(v) for v in vals]
    if not grid:
        raise UsageError("--grid: give at least one axis, e.g. --grid Q=10,20,30")
    return grid


def point_variant(base: Scenario, solver: str, options: Mapping[str, Any], params: Mapping[str, Any]) -> Variant:
    """The variant of one grid point (validated: scenario values, option names)."""
    solver = str(params.get("solver", solver))
    known = controller_class(solver).options
    cost: dict[str, Any] = {}
    changes: dict[str, Any] = {}
    opts = dict(options)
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
            axes = list(COST_AXES) + ["T", "margin", "steps", "solver"] + sorted(known)
            raise UsageError(f"--grid {key}: not a cost key, scenario key or option of '{solver}'; "
                             f"axes: {', '.join(axes)}")
    unknown = set(options) - set(known)
    if unknown:
        raise UsageError(f"option(s) {', '.join(sorted(unknown))} not known to '{solver}'; "
                         f"known: {', '.join(known) or 'none'}")
    if cost:
        changes["cost"] = cost
    scenario = base.replace(**changes) if changes else base
    label = " ".join(f"{k}={v}" for k, v in params.items())
    return Variant(label=label, solver=solver, scenario=scenario, options=tuple(sorted(opts.items())),
                   params=tuple(params.items()))


@dataclass
class SweepResult(ComparisonResult):
    """A :class:`~mpc.compare.ComparisonResult` over grid points, with the grid."""

    grid: dict[str, list[Any]] = field(default_factory=dict)
    kind: str = "sweep"

    def to_dict(self) -> dict[str, Any]:
        return {"grid": self.grid, **super().to_dict()}

    def write(self, out_dir: str | Path, plot: bool = True) -> dict[str, Path]:
        files = super().write(out_dir, plot=plot)
        if plot and len(self.grid) == 2:
            files["heatmap"] = write_heatmap(self, Path(out_dir) / "heatmap.png")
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


def write_heatmap(result: SweepResult, path: Path) -> Path:
    """Mean final_error, mean closed-loop cost and median step time over a two-axis grid."""
    import matplotlib.pyplot as plt
    (ka, va), (kb, vb) = result.grid.items()
    panels = [("final_error", "mean", "final_error (mean)"), ("closed_loop_cost", "mean", "closed-loop cost (mean)"),
              ("step_time_ms", "median", "step time median [ms]")]
    fig, axes = plt.subplots(1, 3, figsize=(4.2 * 3, 0.5 * len(va) + 2.8))
    for ax, (metric, stat, title) in zip(axes, panels):
        m = result.table(metric, stat)
        im = ax.imshow(m, cmap="viridis_r", aspect="auto")
        ax.set_xticks(range(len(vb)), [str(v) for v in vb])
        ax.set_yticks(range(len(va)), [str(v) for v in va])
        ax.set_xlabel(kb)
        ax.set_ylabel(ka)
        ax.set_title(title, fontsize=9)
        mid = np.nanmean(m)
        for (i, j), val in np.ndenumerate(m):
            ax.text(j, i, f"{val:.3g}", ha="center", va="center", fontsize=8, color="w" if val > mid else "k")
        fig.colorbar(im, ax=ax, shrink=0.8)
    fig.suptitle(f"{result.variants[0].solver if 'solver' not in result.grid else ''} sweep, "
                 f"{len(result.seeds)} seed(s)", fontsize=10)
    fig.tight_layout()
    return _save(fig, path)


def sweep(scenario: Scenario, solver: str, grid: Mapping[str, Sequence[Any]],
          seeds: int | Sequence[int] = DEFAULT_SEEDS, *, noise: bool = True, options: Mapping[str, Any] | None = None,
          max_step_ms: float | None = None, workers: int = 1, dask: str | None = None,
          progress: bool | None = False, oracle: bool | None = None) -> SweepResult:
    """Run ``solver`` (options ``options``) at every point of ``grid`` on every seed.

    ``grid`` maps axis names (see the module docstring) to values; points are
    the cartesian product in the order given.  Everything is validated (solver,
    axes, every point's scenario) before anything runs.  Without noise, one seed
    is run and (``oracle``, default: when there is no noise) each point's cost is
    divided by its own oracle's (its weights define the problem).
    """
    if not grid:
        raise UsageError("grid: give at least one axis")
    grid = {k: list(v) for k, v in grid.items()}
    for k, v in grid.items():
        if not v:
            raise UsageError(f"grid axis {k}: no values")
    if "solver" in grid:
        grid["solver"] = resolve_solvers(grid["solver"])
    else:
        resolve_solvers([solver])
    variants = [point_variant(scenario, solver, options or {}, dict(zip(grid, values)))
                for values in itertools.product(*grid.values())]
    seed_list = seed_range(scenario, seeds, noise)
    runs = execute(variants, seed_list, RunSettings(noise=noise, max_step_ms=max_step_ms),
                   workers=workers, dask=dask, progress=progress, desc="sweep")
    result = SweepResult(variants=variants, seeds=seed_list, noise=noise, runs=runs, grid=grid)
    if oracle if oracle is not None else not noise:
        from .oracle import solve_oracle
        cache: dict[str, float] = {}
        for v in variants:  # the oracle does not depend on the horizon or the controller's options
            key = v.scenario.replace(cost={"horizon": 1}).fingerprint()
            if key not in cache:
                cache[key] = solve_oracle(v.scenario).cost
            result.oracle_costs[v.label] = cache[key]
    return result
