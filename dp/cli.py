"""``mpc-track gpi ...``: solve a grid policy and write it to disk.

    mpc-track gpi solve [--scenario FILE] [--preset NAME] [grid options] [--method vi|pi|gpi]
                        [--gamma G] [--tol T] --out FILE.npz
    mpc-track gpi info FILE.npz

``solve`` writes the policy (``FILE.npz``, see :mod:`dp.policy`) and ``FILE.json`` with the keys
``states``, ``controls``, ``method``, ``gamma``, ``iterations``, ``residual``, ``converged``,
``build_s``, ``solve_s``, ``peak_memory_mb`` (and more: the grid, the error bound, the residual
history, ...).  Grid options override the preset's values.  Exit status: 0 solved to the
tolerance, 1 stopped at ``--max-iter`` before it (files still written), 2 bad input (one
``error: ...`` line on stderr).

:func:`add_gpi_parser` plugs this into another argparse program (``mpc.cli``);
``python -m dp.cli gpi solve ...`` runs it on its own.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Sequence

from mpc.io import atomic_write_text
from mpc.scenario import ScenarioError, load_scenario

from .grid import PRESETS, GridError, GridSpec, preset
from .policy import PolicyFileError, load_policy, policy_fingerprint, save_policy, solve_policy
from .solvers import METHODS
from .model import ModelOptions, check_model

_GRID_OPTS = (("n_x", int, "position-error nodes along x"), ("n_y", int, "position-error nodes along y"),
              ("n_theta", int, "heading-error nodes (periodic, full circle)"),
              ("xy_max", float, "position-error half width in metres"),
              ("cluster_xy", float, "0 uniform .. <1 denser near zero (position)"),
              ("cluster_theta", float, "0 uniform .. <1 denser near zero (heading)"),
              ("n_v", int, "speed controls"), ("n_w", int, "turn-rate controls"))


def add_gpi_parser(subparsers) -> argparse.ArgumentParser:
    """Add the ``gpi`` command (with ``solve`` and ``info``) to an argparse ``subparsers`` object."""
    p = subparsers.add_parser("gpi", help="solve grid policies for the gpi controller (dynamic programming)",
                              description="Generalised policy iteration on a grid of the error state.")
    sub = p.add_subparsers(dest="gpi_command", metavar="{solve,info}")
    p.set_defaults(func=lambda args: _usage(p))

    s = sub.add_parser("solve", help="build and solve the grid MDP, write FILE.npz and FILE.json",
                       description="Build and solve the grid MDP; write the policy and a JSON summary.")
    s.add_argument("--scenario", metavar="FILE", help="scenario TOML (default: the default scenario)")
    s.add_argument("--preset", default="default", choices=sorted(PRESETS),
                   help="grid preset (default: %(default)s); grid options below override it")
    g = s.add_argument_group("grid options")
    for name, typ, help_ in _GRID_OPTS:
        g.add_argument("--" + name.replace("_", "-"), dest=name, type=typ, metavar="N" if typ is int else "X",
                       help=help_)
    s.add_argument("--method", default="gpi", choices=METHODS, help="solver (default: %(default)s)")
    s.add_argument("--gamma", type=float, default=ModelOptions.gamma, help="discount in (0, 1] (default: %(default)s)")
    s.add_argument("--tol", type=float, default=1e-2,
                   help="guaranteed sup-norm accuracy of the value (default: %(default)s)")
    s.add_argument("--max-iter", type=int, default=200, help="most improvement sweeps (default: %(default)s)")
    s.add_argument("--eval-sweeps", type=int, default=5,
                   help="gpi: fixed-policy sweeps per improvement (default: %(default)s)")
    s.add_argument("--collision-penalty", type=float, default=ModelOptions.collision_penalty)
    s.add_argument("--exit-penalty", type=float, default=ModelOptions.exit_penalty)
    s.add_argument("--noise-cutoff", type=float, default=ModelOptions.noise_cutoff)
    s.add_argument("--out", required=True, metavar="FILE.npz", help="where to write the policy")
    s.add_argument("--progress", action=argparse.BooleanOptionalAction, default=None,
                   help="progress bar with the residual (default: when stderr is a terminal)")
    s.set_defaults(func=solve_command)

    i = sub.add_parser("info", help="print a policy file's summary as JSON")
    i.add_argument("file", metavar="FILE.npz")
    i.add_argument("--scenario", metavar="FILE", help="also check the policy against this scenario")
    i.set_defaults(func=info_command)
    return p


def _usage(p: argparse.ArgumentParser) -> int:
    p.print_usage(sys.stderr)
    print("error: gpi needs a command: solve or info", file=sys.stderr)
    return 2


def _error(msg: str) -> int:
    print(f"error: {msg}".replace("\n", " "), file=sys.stderr)
    return 2


def solve_command(args: argparse.Namespace) -> int:
    try:
        scenario = load_scenario(args.scenario)
    except ScenarioError as exc:
        return _error(str(exc))
    out = Path(args.out)
    if out.suffix != ".npz":
        return _error(f"--out must name a .npz file, got {args.out}")
    try:
        grid = preset(args.preset)
        over = {name: getattr(args, name) for name, _, _ in _GRID_OPTS if getattr(args, name, None) is not None}
        if over:
            grid = GridSpec.from_dict({**grid.to_dict(), **over})
        model = ModelOptions(gamma=args.gamma, collision_penalty=args.collision_penalty,
                             exit_penalty=args.exit_penalty, noise_cutoff=args.noise_cutoff)
        if not args.tol > 0:
            raise GridError(f"--tol must be > 0, got {args.tol}")
        if args.max_iter < 1 or args.eval_sweeps < 0:
            raise GridError("--max-iter must be >= 1 and --eval-sweeps >= 0")
        check_model(scenario, grid, model)
    except GridError as exc:
        return _error(str(exc))
    progress = sys.stderr.isatty() if args.progress is None else args.progress
    t0 = time.perf_counter()
    policy, res = solve_policy(scenario, grid, model, method=args.method, tol=args.tol, max_iter=args.max_iter,
                               eval_sweeps=args.eval_sweeps, progress=progress)
    try:
        save_policy(policy, out)
    except OSError as exc:
        return _error(f"cannot write {out}: {exc.strerror or exc}")
    info = policy.info
    summary = {
        "states": info["states"], "controls": info["controls"], "method": res.method, "gamma": res.gamma,
        "iterations": res.iterations, "eval_sweeps": res.eval_sweeps, "residual": res.residual,
        "converged": res.converged, "tol": res.tol, "error_bound": res.error_bound,
        "build_s": info["build_s"], "solve_s": res.time_s, "total_s": time.perf_counter() - t0,
        "peak_memory_mb": info["peak_memory_mb"], "residuals": res.residuals,
        "grid": grid.to_dict(), "model": model.to_dict(), "scenario": scenario.name,
        "scenario_fingerprint": policy_fingerprint(scenario), "policy_file": str(out),
    }
    js = out.with_suffix(".json")
    try:
        atomic_write_text(js, json.dumps(summary, indent=2) + "\n")
    except OSError as exc:
        return _error(f"cannot write {js}: {exc.strerror or exc}")
    state = "converged" if res.converged else f"NOT converged after --max-iter {res.iterations}"
    print(f"gpi {res.method}: {summary['states']:,} states x {summary['controls']} controls, {state} in "
          f"{res.iterations} sweeps (+{res.eval_sweeps} evaluation), |V - V*| <= {res.error_bound:.3g}; "
          f"build {summary['build_s']:.2f} s, solve {res.time_s:.2f} s, peak {summary['peak_memory_mb']:.0f} MiB "
          f"-> {out}, {js}")
    return 0 if res.converged else 1


def info_command(args: argparse.Namespace) -> int:
    try:
        scenario = load_scenario(args.scenario) if args.scenario else None
        pol = load_policy(args.file, scenario)
    except (ScenarioError, PolicyFileError) as exc:
        return _error(str(exc))
    print(json.dumps({"fingerprint": pol.fingerprint, "grid": pol.grid.to_dict(), "model": pol.model.to_dict(),
                      "solve": pol.info}, indent=2))
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m dp.cli")
    sub = parser.add_subparsers(dest="command", required=True)
    add_gpi_parser(sub)
    args = parser.parse_args(argv)
    return int(args.func(args))


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
