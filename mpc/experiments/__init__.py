"""Experiments: controllers compared on the same noise, parameter sweeps, and their reports.

- :mod:`~mpc.experiments.runner`: variants, seeds, solver names, running on processes or Dask;
- :mod:`~mpc.experiments.compare`: aggregates over seeds and :func:`compare`;
- :mod:`~mpc.experiments.sweep`: grids of weights, horizons, margins or options and :func:`sweep`;
- :mod:`~mpc.experiments.report`: the JSON, markdown and CSV tables and the figures.
"""

from .compare import METRICS, ComparisonResult, aggregate, compare
from .runner import (
    DEFAULT_SEEDS,
    RunSettings,
    SolverSpec,
    Variant,
    build,
    buildable,
    dask_client,
    execute,
    option_names,
    resolve_solvers,
    route_options,
    run_variant,
    seed_range,
    solver_spec,
    solver_specs,
    split_top,
    variant_options,
)
from .sweep import SweepResult, point_variant, sweep

__all__ = [
    "DEFAULT_SEEDS",
    "METRICS",
    "ComparisonResult",
    "RunSettings",
    "SolverSpec",
    "SweepResult",
    "Variant",
    "aggregate",
    "build",
    "buildable",
    "compare",
    "dask_client",
    "execute",
    "option_names",
    "point_variant",
    "resolve_solvers",
    "route_options",
    "run_variant",
    "seed_range",
    "solver_spec",
    "solver_specs",
    "split_top",
    "sweep",
    "variant_options",
]
