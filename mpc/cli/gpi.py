"""``mpc-track gpi solve|info|risk``: solve a grid policy for the gpi controller and write it to disk; draw
the safety shield's failure probability.

    mpc-track gpi solve [--scenario FILE] [--preset NAME] [grid options] [--method vi|pi|gpi]
                        [--gamma G] [--tol T] [--threads N] --out FILE.npz | --dry-run
    mpc-track gpi info FILE.npz [--scenario FILE]
    mpc-track gpi risk --step K --out FILE.png [--scenario FILE] [--policy FILE.npz] [--horizon H]

``risk`` draws ``F*`` (:mod:`dp.safety`: the least probability of a collision within the shield's look-ahead)
over the workspace for a robot on the reference's heading at step ``K``, the discs drawn; the scenario's
policy comes from ``--policy`` or the cache (solved once if needed, as ``--solver gpi`` does).

``solve`` writes the policy (``FILE.npz``, see :mod:`dp.policy`) and ``FILE.json`` with the keys
``states``, ``controls``, ``method``, ``gamma``, ``iterations``, ``residual``, ``converged``,
``build_s``, ``solve_s``, ``peak_memory_mb`` (and more: the grid, the error bound, the residual
history, ...).  Grid options override the preset's values.  Before it builds anything it prints the
solve's size (states, stages, controls, the memory of the solve and of a guided run's tables:
:func:`dp.size.solve_size`) and refuses, in one line, a solve that would not fit in the memory
available; ``--dry-run`` prints the size and stops there.  Exit status: 0 solved to the tolerance
(or, with ``--dry-run``, fits), 1 stopped at ``--max-iter`` before it (files still written), 2 bad
input or too large.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from dp.grid import PRESETS, GridSpec, preset
from dp.model import ModelOptions, check_model, horizon_of
from dp.policy import load_policy, policy_fingerprint, save_policy, solve_policy
from dp.size import available_memory, solve_size
from dp.solvers import METHODS

from ..controllers.shield import DEFAULT_HORIZON, MAX_HORIZON
from ..errors import GridError
from ..io import atomic_write, atomic_write_text
from ..scenario import load_scenario
from .options import UsageError

_GRID_OPTS = (
    ("n_x", int, "position-error nodes along x"),
    ("n_y", int, "position-error nodes along y"),
    ("n_theta", int, "heading-error nodes (periodic, full circle)"),
    ("xy_max", float, "position-error half width in metres"),
    ("cluster_xy", float, "0 uniform .. <1 denser near zero (position)"),
    ("cluster_theta", float, "0 uniform .. <1 denser near zero (heading)"),
    ("n_v", int, "speed controls"),
    ("n_w", int, "turn-rate controls"),
)


def add_parser(subparsers: Any) -> None:
    """Add ``gpi`` with its commands ``solve`` and ``info``."""
    p = subparsers.add_parser(
        "gpi",
        help="solve grid policies for the gpi controller (dynamic programming)",
        description="Generalised policy iteration on a grid of the error state.",
    )
    sub = p.add_subparsers(dest="gpi_command", metavar="{solve,info,risk}")
    sub.required = True

    s = sub.add_parser(
        "solve",
        help="build and solve the grid MDP, write FILE.npz and FILE.json",
        description="Build and solve the grid MDP; write the policy and a JSON summary.",
    )
    s.add_argument(
        "--scenario", metavar="FILE|NAME", help="scenario TOML or bundled name (default: the default scenario)"
    )
    s.add_argument(
        "--preset",
        default="default",
        choices=sorted(PRESETS),
        help="grid preset (default: %(default)s); grid options below override it",
    )
    g = s.add_argument_group("grid options")
    for name, typ, help_ in _GRID_OPTS:
        flag = "--" + name.replace("_", "-")
        g.add_argument(flag, dest=name, type=typ, metavar="N" if typ is int else "X", help=help_)
    s.add_argument("--method", default="gpi", choices=METHODS, help="solver (default: %(default)s)")
    s.add_argument("--gamma", type=float, default=ModelOptions.gamma, help="discount in (0, 1] (default: %(default)s)")
    s.add_argument(
        "--tol", type=float, default=1e-2, help="guaranteed sup-norm accuracy of the value (default: %(default)s)"
    )
    s.add_argument("--max-iter", type=int, default=200, help="most improvement sweeps (default: %(default)s)")
    s.add_argument(
        "--eval-sweeps", type=int, default=5, help="gpi: fixed-policy sweeps per improvement (default: %(default)s)"
    )
    s.add_argument("--collision-penalty", type=float, default=ModelOptions.collision_penalty)
    s.add_argument("--exit-penalty", type=float, default=ModelOptions.exit_penalty)
    s.add_argument("--noise-cutoff", type=float, default=ModelOptions.noise_cutoff)
    s.add_argument("--out", metavar="FILE.npz", help="where to write the policy (required unless --dry-run)")
    s.add_argument(
        "--dry-run",
        action="store_true",
        help="print the solve's size (states, memory) and whether it fits; solve nothing",
    )
    s.add_argument(
        "--threads",
        type=int,
        default=None,
        help="threads a stage's backup is split over (default: 1, or $MPC_TRACK_DP_THREADS)",
    )
    s.add_argument(
        "--progress",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="progress bar with the residual (default: when stderr is a terminal)",
    )

    i = sub.add_parser("info", help="print a policy file's summary as JSON")
    i.add_argument("file", metavar="FILE.npz")
    i.add_argument(
        "--scenario", metavar="FILE|NAME", help="also check the policy against this scenario (a file or a bundled name)"
    )

    r = sub.add_parser(
        "risk",
        help="draw the safety shield's failure probability over the workspace at a step",
        description="F* (the least probability of a collision within the shield's look-ahead, dp.safety) over the "
        "workspace for a robot on the reference's heading at step K; the discs and the reference drawn.",
    )
    r.add_argument("--step", type=int, required=True, metavar="K", help="the step (its reference heading and stage)")
    r.add_argument("--out", required=True, metavar="FILE.png", help="the image to write")
    r.add_argument(
        "--scenario", metavar="FILE|NAME", help="scenario TOML or bundled name (default: the default scenario)"
    )
    r.add_argument("--policy", metavar="FILE.npz", help="the GPI policy (default: the cache, solved if needed)")
    r.add_argument(
        "--horizon", type=int, default=DEFAULT_HORIZON, help="the look-ahead H in steps (default: %(default)s)"
    )
    r.add_argument("--resolution", type=float, default=0.05, help="raster spacing in metres (default: %(default)s)")


def run(args: argparse.Namespace) -> int:
    commands = {"solve": solve_command, "info": info_command, "risk": risk_command}
    return commands[args.gpi_command](args)


def solve_command(args: argparse.Namespace) -> int:
    scenario = load_scenario(args.scenario)
    if args.out is None and not args.dry_run:
        raise UsageError("--out FILE.npz is required (or --dry-run to print the solve's size)")
    out = Path(args.out or "policy.npz")
    if out.suffix != ".npz":
        raise UsageError(f"--out must name a .npz file, got {args.out}")
    if args.threads is not None and args.threads < 1:
        raise UsageError(f"--threads must be >= 1, got {args.threads}")
    grid = preset(args.preset)
    over = {name: getattr(args, name) for name, _, _ in _GRID_OPTS if getattr(args, name, None) is not None}
    if over:
        grid = GridSpec.from_dict({**grid.to_dict(), **over})
    model = ModelOptions(
        gamma=args.gamma,
        collision_penalty=args.collision_penalty,
        exit_penalty=args.exit_penalty,
        noise_cutoff=args.noise_cutoff,
    )
    if not args.tol > 0:
        raise GridError(f"--tol must be > 0, got {args.tol}")
    if args.max_iter < 1 or args.eval_sweeps < 0:
        raise GridError("--max-iter must be >= 1 and --eval-sweeps >= 0")
    horizon = horizon_of(scenario)
    size = solve_size(grid, horizon)
    have = available_memory()
    room = f"{have / 2**30:.1f} GiB available" if have is not None else "the memory available is unknown"
    print(f"gpi solve: {horizon.describe()}, {size.describe()}; {room}", flush=True)
    check_model(scenario, grid, model, horizon)  # one line, exit 2, where it does not fit
    if args.dry_run:
        return 0
    progress = sys.stderr.isatty() if args.progress is None else args.progress
    t0 = time.perf_counter()
    policy, res = solve_policy(
        scenario,
        grid,
        model,
        method=args.method,
        tol=args.tol,
        max_iter=args.max_iter,
        eval_sweeps=args.eval_sweeps,
        progress=progress,
        threads=args.threads,
    )
    _write(out, lambda: save_policy(policy, out))
    info = policy.info
    summary = {
        "states": info["states"],
        "controls": info["controls"],
        "method": res.method,
        "gamma": res.gamma,
        "iterations": res.iterations,
        "eval_sweeps": res.eval_sweeps,
        "residual": res.residual,
        "converged": res.converged,
        "tol": res.tol,
        "error_bound": res.error_bound,
        "build_s": info["build_s"],
        "solve_s": res.time_s,
        "total_s": time.perf_counter() - t0,
        "peak_memory_mb": info["peak_memory_mb"],
        "estimate": size.to_dict(),
        "residuals": res.residuals,
        "grid": grid.to_dict(),
        "model": model.to_dict(),
        "scenario": scenario.name,
        "scenario_fingerprint": policy_fingerprint(scenario),
        "policy_file": str(out),
    }
    js = out.with_suffix(".json")
    _write(js, lambda: atomic_write_text(js, json.dumps(summary, indent=2) + "\n"))
    state = "converged" if res.converged else f"NOT converged after --max-iter {res.iterations}"
    print(
        f"gpi {res.method}: {summary['states']:,} states x {summary['controls']} controls, {state} in "
        f"{res.iterations} sweeps (+{res.eval_sweeps} evaluation), |V - V*| <= {res.error_bound:.3g}; "
        f"build {summary['build_s']:.2f} s, solve {res.time_s:.2f} s, peak {summary['peak_memory_mb']:.0f} MiB "
        f"-> {out}, {js}"
    )
    return 0 if res.converged else 1


def _write(path: Path, write: Callable[[], object]) -> None:
    """Run ``write()``; a file that cannot be written is one error line, not a traceback."""
    try:
        write()
    except OSError as exc:
        raise UsageError(f"cannot write {path}: {exc.strerror or exc}") from None


def info_command(args: argparse.Namespace) -> int:
    scenario = load_scenario(args.scenario) if args.scenario else None
    pol = load_policy(args.file, scenario)
    summary = {
        "fingerprint": pol.fingerprint,
        "grid": pol.grid.to_dict(),
        "model": pol.model.to_dict(),
        "solve": pol.info,
    }
    print(json.dumps(summary, indent=2))
    return 0


def risk_command(args: argparse.Namespace) -> int:
    from dp.safety import risk_model

    from ..plots import plot_risk_map

    scenario = load_scenario(args.scenario)
    out = Path(args.out)
    if out.suffix.lower() not in (".png", ".pdf", ".svg"):
        raise UsageError(f"--out must name a .png, .pdf or .svg file, got {args.out}")
    if out.is_dir() or not out.parent.is_dir():
        raise UsageError(f"--out {out}: cannot write a file there; give a file path in an existing folder")
    if args.step < 0:
        raise UsageError(f"--step: must be >= 0, got {args.step}")
    if not 1 <= args.horizon <= MAX_HORIZON:
        raise UsageError(f"--horizon: must be in [1, {MAX_HORIZON}], got {args.horizon}")
    if not 0.005 <= args.resolution <= 1.0:
        raise UsageError(f"--resolution: must be in [0.005, 1] metres, got {args.resolution:g}")
    risk = risk_model(scenario, "gpi risk", policy=args.policy, horizon=args.horizon)
    xmin, xmax, ymin, ymax = scenario.limits.workspace
    xs = np.arange(xmin, xmax + 1e-9, args.resolution)
    ys = np.arange(ymin, ymax + 1e-9, args.resolution)
    heading = scenario.reference_at(args.step)[2]
    X = np.stack(np.meshgrid(xs, ys, indexing="ij"), axis=-1).reshape(-1, 2)
    _, F = risk.safest(args.step, np.column_stack([X, np.full(len(X), heading)]))
    F = F.reshape(len(xs), len(ys))
    F[scenario.clearance(X).reshape(F.shape) < 0] = 1.0  # inside a disc: failed already
    title = (
        f"{scenario.name}: least failure probability within H = {args.horizon} steps, step {args.step}, "
        f"heading {np.degrees(heading):.0f} deg"
    )
    _write(
        out,
        lambda: atomic_write(
            out, lambda tmp: plot_risk_map(scenario, xs, ys, F, args.step, tmp, title, format=out.suffix[1:].lower())
        ),
    )
    print(f"gpi risk: F* in [{F.min():.2g}, {F.max():.2g}] over {F.size:,} points at step {args.step} -> {out}")
    return 0
