"""``mpc-track suite`` (the leaderboard) and ``mpc-track scenario --family F --instance I [--write FILE.toml]``.

Everything is validated before anything runs or is written: an unknown family
(with the closest name), a count below one, an ``--out`` that is a file or sits
where nothing can be written are each one line naming the flag, exit status 2.
"""

from __future__ import annotations

import argparse
import os
import time
from pathlib import Path

from ..suite.families import FAMILIES, UnknownFamilyError, family
from ..suite.runner import DEFAULT_INSTANCES, DEFAULT_SEEDS
from .options import UsageError, add_solver_options, controller_options, max_step_ms, out_dir, scenario_from_args

DEFAULT_SOLVERS = "osqp,ipopt"


def _count(flag: str, value: int, low: int) -> int:
    if value < low:
        raise UsageError(f"{flag}: must be >= {low}, got {value}")
    return value


def list_families() -> str:
    width = max(map(len, FAMILIES))
    lines = []
    for f in FAMILIES.values():
        lines.append(f"  {f.name:<{width}}  {f.summary}")
        lines.append(f"  {'':<{width}}    {f.parameters}")
    return "\n".join(lines) + "\n"


def run(args: argparse.Namespace) -> int:
    """The ``suite`` command."""
    if args.list:
        print(list_families(), end="")
        return 0
    from ..experiments import resolve_solvers, route_options
    from ..suite.families import select
    from ..suite.report import markdown, write
    from ..suite.runner import run_suite

    try:
        select(args.families)
    except UnknownFamilyError as exc:
        raise UsageError(f"--families {args.families}: {exc}") from None
    instances = _count("--instances", args.instances, 1)
    seeds = _count("--seeds", args.seeds, 1)
    first = _count("--seed", args.seed, 0)
    workers = _count("--workers", args.workers, 1)
    steps = None if args.steps is None else _count("--steps", args.steps, 1)
    limit_ms = max_step_ms(args)
    if args.dask is not None:
        import importlib.util

        if importlib.util.find_spec("distributed") is None:
            raise UsageError(
                "--dask needs Dask's distributed scheduler: pip install 'dask[distributed]' "
                "(or, in the mpc-track checkout, pip install '.[dask]')"
            )
    out = out_dir(args.out)
    solvers = resolve_solvers(args.solvers)
    options = route_options(solvers, controller_options(args))
    t0 = time.perf_counter()
    result = run_suite(
        solvers,
        args.families,
        instances,
        seeds,
        first,
        workers=workers,
        dask=args.dask,
        progress=False if args.no_progress else None,
        steps=steps,
        max_step_ms=limit_ms,
        options=options,
        agent_free_runs=args.agent_free,
    )
    wall = time.perf_counter() - t0
    print(markdown(result), end="")
    print(f"\n{len(result.runs)} runs in {wall:.1f} s")
    if out is not None:
        files = write(result, out, plot=not args.no_plot)
        print("wrote " + ", ".join(str(p) for p in files.values()))
    return 0


def add_parser(subparsers) -> argparse.ArgumentParser:
    """Add ``suite``."""
    p = subparsers.add_parser(
        "suite",
        help="run solvers over procedural scenario families (a leaderboard no controller was tuned on)",
        description="Every solver on every (family, instance, seed): instance i runs seeds "
        "FIRST + i*M .. FIRST + i*M + M - 1, the same for every solver.  Writes suite.json (every run, "
        "and per solver x family: collisions, stalls, failures, cost ratio to the best solver, step "
        "times), suite.md (the leaderboard), suite.csv and suite.png.  --list describes the families.",
    )
    p.add_argument(
        "--solvers",
        default=DEFAULT_SOLVERS,
        help="comma-separated registered solvers, glob patterns or variants with options in brackets, "
        "labelled by their text, e.g. 'osqp,osqp[candidates=true],ipopt[terminal=gpi]' (quote it "
        f"for the shell); default {DEFAULT_SOLVERS}",
    )
    p.add_argument("--families", default="all", metavar="all|F1,F2", help="families to run (default all)")
    p.add_argument(
        "--instances",
        type=int,
        default=DEFAULT_INSTANCES,
        metavar="N",
        help=f"instances per family (default {DEFAULT_INSTANCES})",
    )
    p.add_argument(
        "--seeds",
        type=int,
        default=DEFAULT_SEEDS,
        metavar="M",
        help=f"noise seeds per instance (default {DEFAULT_SEEDS})",
    )
    p.add_argument("--seed", type=int, default=0, metavar="FIRST", help="the first seed (default 0)")
    p.add_argument("--steps", type=int, metavar="N", help="override every scenario's number of steps")
    add_solver_options(p)
    par = p.add_mutually_exclusive_group()
    par.add_argument("--workers", type=int, default=1, metavar="N", help="local worker processes (default 1)")
    par.add_argument("--dask", metavar="ADDRESS", help="a Dask scheduler tcp://host:port, or 'local'")
    p.add_argument("--out", metavar="DIR", help="write suite.json, suite.md, suite.csv and suite.png here")
    p.add_argument("--no-plot", action="store_true", help="with --out: skip suite.png")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--list", action="store_true", help="describe the families and their parameters, and exit")
    from .experiments import add_agent_free_option

    add_agent_free_option(p)
    return p


# ----------------------------------------------------------------------------- scenario --family / --write
def add_scenario_export(p: argparse.ArgumentParser) -> None:
    """Give the ``scenario`` command ``--family``, ``--instance`` and ``--write``."""
    g = p.add_argument_group("suite")
    g.add_argument("--family", metavar="NAME", help="start from this suite family's instance (see suite --list)")
    g.add_argument("--instance", type=int, default=0, metavar="I", help="with --family: the instance (default 0)")
    g.add_argument(
        "--write", metavar="FILE.toml", help="write the resolved scenario as TOML (run/compare --scenario reads it)"
    )


def scenario(args: argparse.Namespace) -> int:
    """The ``scenario`` command: print the resolved scenario as JSON, or write it as TOML."""
    from mpc.io import atomic_write_text, to_json, to_toml

    base = None
    if args.family is not None:
        if args.scenario is not None:
            raise UsageError("--family and --scenario: give one of them")
        if args.instance < 0:
            raise UsageError(f"--instance: must be >= 0, got {args.instance}")
        try:
            base = family(args.family)(args.instance)
        except UnknownFamilyError as exc:
            raise UsageError(f"--family {args.family}: {exc}") from None
    sc = scenario_from_args(args, base=base)
    if args.write is None:
        print(to_json(sc.to_dict()), end="")
        return 0
    path = Path(args.write)
    if path.is_dir() or not path.parent.is_dir() or not os.access(path.parent, os.W_OK | os.X_OK):
        raise UsageError(f"--write {path}: cannot write a file there; give a file path in a writable folder")
    atomic_write_text(path, to_toml(sc.to_dict()))
    print(f"wrote {path}")
    return 0
