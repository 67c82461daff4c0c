"""``mpc-track compare``, ``oracle`` and ``sweep``: solvers side by side, the whole-run optimum, parameter grids."""

from __future__ import annotations

import argparse
import importlib.util
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from ..experiments import (
    DEFAULT_SEEDS,
    ComparisonResult,
    compare,
    resolve_solvers,
    route_options,
    seed_range,
    split_top,
    sweep,
)
from ..experiments.runner import DASK_HINT
from ..io import atomic_write_text, to_json
from ..scenario import Scenario
from .options import (
    UsageError,
    add_scenario_options,
    add_solver_options,
    controller_options,
    max_step_ms,
    out_dir,
    parse_value,
    print_table,
    print_written,
    scenario_from_args,
)


def add_parser(subparsers: Any) -> None:
    """Add ``compare``, ``oracle`` and ``sweep``."""
    p = subparsers.add_parser(
        "compare",
        help="run several solvers on the same seeds (same noise) and tabulate them",
        description="Every solver runs on the same noise sequences; per solver: mean ± std over seeds "
        "of final_error, RMS position error, closed-loop cost, collisions, failures, and "
        "pooled step-time median and p95.  --no-noise divides each cost by the oracle's.",
    )
    p.add_argument(
        "--solvers",
        default="all",
        help="comma-separated registered solvers, glob patterns (e.g. 'qpsolvers:*') or variants with options "
        "in brackets, labelled by their text: 'osqp,osqp[terminal=gpi],ipopt[candidates=false,risk=0.01]' "
        "(quote it for the shell; --opt/--terminal/--risk apply to every solver that knows them, a "
        "variant's own options win); default 'all': every available solver outside the qpsolvers family",
    )
    add_scenario_options(p)
    add_solver_options(p)
    add_run_options(p, default_workers=1)
    add_agent_free_option(p)

    p = subparsers.add_parser(
        "oracle",
        help="solve the noise-free whole-run problem at once (the yardstick for any CEC)",
        description="All `steps` controls in one IPOPT NLP from the start state, no noise, "
        "undiscounted: its closed-loop cost bounds any receding-horizon controller's "
        "noise-free cost from below (up to IPOPT's local optimality). Exit 1 if IPOPT "
        "does not report success.",
    )
    add_scenario_options(p)
    p.add_argument("--terminal", action="store_true", help="add the CEC's terminal cost at the end of the run")
    p.add_argument(
        "--heading",
        choices=("unwrapped", "raw"),
        default="unwrapped",
        help="reference heading the NLP is posed with (raw: finds a worse local optimum)",
    )
    p.add_argument(
        "--out", metavar="DIR", help="write oracle.json, summary.json, trajectory.csv and trajectory.png here"
    )
    p.add_argument("--no-plot", action="store_true", help="with --out: skip trajectory.png")

    workers = min(2, os.cpu_count() or 1)
    p = subparsers.add_parser(
        "sweep",
        help="run one solver over a grid of weights, horizons, margins or options, in parallel",
        description="The cartesian product of every --grid axis; each point runs every seed. "
        "Axes: Q, q, R, gamma, horizon (or T), margin, steps, solver, or any option of "
        "the solver's controller.  Local processes by default, or a Dask cluster.",
    )
    p.add_argument(
        "--solver", default="ipopt", help="a registered solver or a variant, e.g. 'ipopt[terminal=gpi]' (default ipopt)"
    )
    p.add_argument(
        "--grid",
        action="append",
        default=[],
        metavar="KEY=V1,V2,...",
        required=True,
        help="a grid axis (repeatable), e.g. --grid Q=10,20,30 --grid horizon=5,10,25 "
        "or --grid 'solver=osqp,osqp[terminal=gpi]'",
    )
    add_scenario_options(p)
    add_solver_options(p)
    add_run_options(p, default_workers=workers)


def run(args: argparse.Namespace) -> int:
    commands = {"compare": compare_command, "oracle": oracle_command, "sweep": sweep_command}
    return commands[args.command](args)


# ----------------------------------------------------------------------------- options of compare and sweep
def add_run_options(p: argparse.ArgumentParser, default_workers: int) -> None:
    """Seeds, parallelism, output: shared by ``compare`` and ``sweep``."""
    g = p.add_argument_group("runs")
    seeds = g.add_mutually_exclusive_group()
    seeds.add_argument(
        "--seeds",
        type=int,
        metavar="N",
        help=f"run N seeds, from --seed (default the scenario's, 10) up; default {DEFAULT_SEEDS}",
    )
    seeds.add_argument("--seed-list", metavar="S1,S2,...", help="run exactly these seeds")
    g.add_argument(
        "--workers",
        type=int,
        default=default_workers,
        metavar="N",
        help=f"local worker processes (default {default_workers}); with --dask local, the cluster's size",
    )
    g.add_argument(
        "--dask",
        metavar="ADDRESS",
        help="run on a Dask cluster: tcp://host:port, or 'local' to start one (needs pip install '.[dask]')",
    )
    g.add_argument("--out", metavar="DIR", help="write the JSON, markdown and CSV tables and the figures here")
    g.add_argument("--no-plot", action="store_true", help="with --out: skip the figures")
    g.add_argument("--no-progress", action="store_true", help="no progress bar")


def add_agent_free_option(p: argparse.ArgumentParser) -> None:
    """``--agent-free`` / ``--no-agent-free``: the agent-free twins of every run (compare and suite)."""
    p.add_argument(
        "--agent-free",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="among moving agents, also run every solver on the same seeds without them, for the cost's ratio to "
        "those runs (default: on where the scenario has agents; it doubles the runs)",
    )


def run_options_from_args(
    args: argparse.Namespace, scenario: Scenario
) -> tuple[list[int], Path | None, dict[str, Any]]:
    """The validated seeds, ``--out`` and the keywords :func:`compare` and :func:`sweep` share."""
    seeds: int | list[int]
    if args.seed_list is not None:
        try:
            seeds = [int(s) for s in args.seed_list.split(",") if s.strip()]
        except ValueError:
            raise UsageError(f"--seed-list {args.seed_list!r}: expected integers, e.g. --seed-list 1,2,3") from None
    else:
        seeds = DEFAULT_SEEDS if args.seeds is None else args.seeds
    seed_list = seed_range(scenario, seeds)
    if args.workers < 1:
        raise UsageError(f"--workers: must be >= 1, got {args.workers}")
    out = out_dir(args.out)
    limit_ms = max_step_ms(args)
    if args.dask is not None and importlib.util.find_spec("distributed") is None:
        raise UsageError(f"--dask needs Dask's distributed scheduler: {DASK_HINT}")
    keywords = {
        "noise": not args.no_noise,
        "max_step_ms": limit_ms,
        "workers": args.workers,
        "dask": args.dask,
        "progress": False if args.no_progress else None,
    }
    return seed_list, out, keywords


def parse_grid(items: Sequence[str]) -> dict[str, list[Any]]:
    """``["Q=10,20", "horizon=5,10"]`` -> ``{"Q": [10, 20], "horizon": [5, 10]}``."""
    grid: dict[str, list[Any]] = {}
    for item in items:
        key, sep, values = item.partition("=")
        key = key.strip().replace("-", "_")
        vals = [v for v in split_top(values) if v]
        if not sep or not key or not vals:
            raise UsageError(f"--grid {item!r}: expected KEY=V1,V2,..., e.g. --grid Q=10,20,30")
        if key in grid:
            raise UsageError(f"--grid {key}: given twice; list all its values in one --grid {key}=...")
        grid[key] = [v if key == "solver" else parse_value(v) for v in vals]
    if not grid:
        raise UsageError("--grid: give at least one axis, e.g. --grid Q=10,20,30")
    return grid


def _finish(result: ComparisonResult, out: Path | None, plot: bool) -> None:
    print(result.markdown(), end="")
    if out is not None:
        print_written(result.write(out, plot=plot))


# ----------------------------------------------------------------------------- the commands
def compare_command(args: argparse.Namespace) -> int:
    sc = scenario_from_args(args)
    seeds, out, keywords = run_options_from_args(args, sc)
    names = resolve_solvers(args.solvers)
    options = route_options(names, controller_options(args))
    result = compare(sc, names, seeds, options=options, agent_free_runs=args.agent_free, **keywords)
    _finish(result, out, not args.no_plot)
    return 0


def oracle_command(args: argparse.Namespace) -> int:
    from ..io import write_run
    from ..oracle import OracleSettings, solve_oracle  # casadi: imported only for this command

    sc = scenario_from_args(args)
    out = out_dir(args.out)
    o = solve_oracle(sc, OracleSettings(terminal=args.terminal, heading=args.heading))
    m = o.result.metrics
    print(
        f"oracle on '{sc.name}': {sc.steps} controls in one NLP, no noise, "
        f"{'with' if args.terminal else 'no'} terminal cost, {args.heading} reference heading:"
    )
    print_table(
        [
            ("ipopt status", f"{o.status} ({o.iterations} iterations, {o.solve_time_s:.2f} s)"),
            ("closed_loop_cost", f"{o.cost:.3f}"),
            ("rms_position_error", f"{m['rms_position_error']:.4f} m"),
            ("final_error", f"{m['final_error']:.3f}"),
            ("min_clearance", f"{m['min_clearance']:.4f} m"),
            ("collisions", f"{m['collisions']}"),
            ("slack", f"{o.slack:.3g}"),
        ]
    )
    if out is not None:
        files = write_run(o.result, out, plot=not args.no_plot)
        files["oracle"] = atomic_write_text(out / "oracle.json", to_json(o.summary()))
        print_written(files)
    return 0 if o.ok else 1


def sweep_command(args: argparse.Namespace) -> int:
    sc = scenario_from_args(args)
    seeds, out, keywords = run_options_from_args(args, sc)
    result = sweep(sc, args.solver, parse_grid(args.grid), seeds, options=controller_options(args), **keywords)
    _finish(result, out, not args.no_plot)
    return 0
