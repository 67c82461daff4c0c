"""``mpc-track``: run, list and compare the tracking controllers from the shell.

Bad input (a scenario key, an option, a solver name) is reported in one line
naming what is wrong, with exit status 2 and no traceback.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any, Sequence

from . import registry
from .controllers.base import OptionError
from .scenario import Scenario, ScenarioError, load_scenario

EXIT_USAGE = 2


class UsageError(Exception):
    """Bad command-line input; printed as one line, exit status 2."""


class _Parser(argparse.ArgumentParser):
    def error(self, message: str):  # one line, not the whole usage block
        self.exit(EXIT_USAGE, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


# ----------------------------------------------------------------------------- shared options
def add_scenario_options(p: argparse.ArgumentParser) -> None:
    """Options that pick and override a scenario; :func:`scenario_from_args` reads them."""
    g = p.add_argument_group("scenario")
    g.add_argument("--scenario", metavar="FILE", help="TOML scenario file (missing keys keep the default)")
    g.add_argument("--seed", type=int, help="noise seed (default: the scenario's, 10)")
    g.add_argument("--steps", type=int, help="number of control steps (default 240)")
    g.add_argument("--no-noise", action="store_true", help="run without motion noise")
    g.add_argument("--horizon", type=int, metavar="T", help="MPC horizon")
    g.add_argument("--Q", type=float, help="position weight (a multiple of the identity)")
    g.add_argument("--q", type=float, help="heading weight")
    g.add_argument("--R", type=float, help="control weight (a multiple of the identity)")
    g.add_argument("--margin", type=float, help="obstacle safety margin [m]")


def add_solver_options(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("solver options")
    g.add_argument("--max-step-ms", type=float, metavar="MS",
                   help="a step whose solve takes longer falls back to the previous plan")
    g.add_argument("--sqp-iters", type=int, metavar="N", help="convex CEC: linearise up to N times per step (1 = RTI)")
    g.add_argument("--policy", metavar="FILE.npz", help="gpi: use this solved policy")
    g.add_argument("--opt", action="append", default=[], metavar="KEY=VALUE",
                   help="any other controller option (repeatable), e.g. --opt tol=1e-8")


def scenario_from_args(args: argparse.Namespace, base: Scenario | None = None) -> Scenario:
    """The scenario of ``--scenario`` (or ``base``, when given) with the command-line overrides."""
    sc = base if base is not None else load_scenario(args.scenario)
    cost: dict[str, Any] = {}
    if args.horizon is not None:
        cost["horizon"] = args.horizon
    for key in ("Q", "q", "R"):
        if getattr(args, key) is not None:
            cost[key] = getattr(args, key)
    changes: dict[str, Any] = {}
    if cost:
        changes["cost"] = cost
    if args.steps is not None:
        changes["steps"] = args.steps
    if args.margin is not None:
        changes["safety_margin"] = args.margin
    if args.seed is not None:
        if args.seed < 0:
            raise ScenarioError("--seed", f"must be >= 0, got {args.seed}")
        changes["noise"] = {"seed": args.seed}
    return sc.replace(**changes) if changes else sc


def parse_value(text: str) -> Any:
    low = text.strip().lower()
    if low in ("true", "false"):
        return low == "true"
    if low in ("none", "null"):
        return None
    for conv in (int, float):
        try:
            return conv(text)
        except ValueError:
            pass
    return text


def controller_options(args: argparse.Namespace) -> dict[str, Any]:
    opts: dict[str, Any] = {}
    for item in args.opt:
        key, sep, value = item.partition("=")
        if not sep or not key:
            raise UsageError(f"--opt {item!r}: expected KEY=VALUE, e.g. --opt tol=1e-8")
        opts[key.strip().replace("-", "_")] = parse_value(value)
    if args.sqp_iters is not None:
        if args.sqp_iters < 1:
            raise UsageError(f"--sqp-iters: must be >= 1, got {args.sqp_iters}")
        opts["sqp_iters"] = args.sqp_iters
    if args.policy is not None:
        opts["policy"] = args.policy
    return opts


def out_dir(path: str | None) -> Path | None:
    """``--out`` as a path (None when not given); refused if it exists and is not a folder."""
    if not path:
        return None
    out = Path(path)
    if out.exists() and not out.is_dir():
        raise UsageError(f"--out {out}: exists and is not a folder; give a folder path")
    return out


def max_step_ms(args: argparse.Namespace) -> float | None:
    """``--max-step-ms``, refused unless > 0 (nan included)."""
    if args.max_step_ms is not None and not args.max_step_ms > 0:
        raise UsageError(f"--max-step-ms: must be > 0, got {args.max_step_ms:g}")
    return args.max_step_ms


def print_table(rows: Sequence[tuple[str, str]]) -> None:
    width = max(len(k) for k, _ in rows)
    for k, v in rows:
        print(f"  {k:<{width}}  {v}")


# ----------------------------------------------------------------------------- commands
def cmd_run(args: argparse.Namespace) -> int:
    from .simulate import simulate
    sc = scenario_from_args(args)
    options = controller_options(args)
    limit_ms = max_step_ms(args)
    out = out_dir(args.out)
    controller = registry.make_controller(args.solver, sc, **options)
    result = simulate(sc, controller, noise=not args.no_noise, max_step_ms=limit_ms,
                      record_plans=bool(args.animate), progress=args.progress)
    s = result.summary()
    t = s["step_time_ms"]
    print(f"{s['solver']} on '{s['scenario']}', seed {s['seed']}{'' if s['noise'] else ' (no noise)'}, "
          f"{s['steps']} steps, T = {s['horizon']}:")
    print_table([
        ("final_error", f"{s['final_error']:.3f}"),
        ("rms_position_error", f"{s['rms_position_error']:.4f} m"),
        ("max_position_error", f"{s['max_position_error']:.4f} m"),
        ("closed_loop_cost", f"{s['closed_loop_cost']:.2f}"),
        ("min_clearance", f"{s['min_clearance']:.4f} m"),
        ("collisions", f"{s['collisions']}"),
        ("step time", f"median {t['median']:.3f} ms, p95 {t['p95']:.3f} ms, max {t['max']:.3f} ms"),
        ("solver_failures", f"{s['solver_failures']}" + (f" {s['solver_failure_kinds']}, applied: "
                                                          f"{', '.join(s['fallbacks_applied'])}" if s['solver_failures'] else "")),
        ("total_time", f"{s['total_time_s']:.2f} s"),
    ])
    if out is not None:
        from .io import write_run
        files = write_run(result, out, plot=not args.no_plot)
        print("wrote " + ", ".join(str(p) for p in files.values()))
    if args.animate:
        from .animate import animate_run
        print(f"wrote {animate_run(result, args.animate)}")
    return 0


def cmd_solvers(args: argparse.Namespace) -> int:
    entries = registry.entries()
    width = max(len(e.name) for e in entries)
    for e in entries:
        state = "available" if e.available else f"missing {', '.join(e.missing())}"
        print(f"  {e.name:<{width}}  {state:<10}  {e.description}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(prog="mpc-track", description="Track a reference among obstacles with MPC (IPOPT, OSQP) or DP (GPI).")
    sub = p.add_subparsers(dest="command", parser_class=_Parser, metavar="COMMAND")
    sub.required = True

    run = sub.add_parser("run", help="run one controller in closed loop and report its metrics")
    run.add_argument("--solver", default="osqp", help="a registered solver (see 'mpc-track solvers'); default osqp")
    add_scenario_options(run)
    add_solver_options(run)
    run.add_argument("--out", metavar="DIR", help="write summary.json, trajectory.csv and trajectory.png here")
    run.add_argument("--no-plot", action="store_true", help="with --out: skip trajectory.png")
    run.add_argument("--animate", metavar="FILE.gif", help="write an animation of the run")
    run.add_argument("--progress", action="store_true", help="show a progress bar")
    run.set_defaults(func=cmd_run)

    sol = sub.add_parser("solvers", help="list the registered solvers and whether each is available")
    sol.set_defaults(func=cmd_solvers)

    scn = sub.add_parser("scenario", help="print the resolved scenario (defaults plus file and overrides) as JSON, "
                                          "or write it as TOML")
    add_scenario_options(scn)
    from .suite import command as suite_command  # the scenario suite: `suite`, and `scenario --family/--write`
    suite_command.add_scenario_export(scn)
    suite_command.add_parser(sub)

    for module in ("mpc.compare", "dp.cli"):  # optional command groups, each adds its own parsers
        _add_commands_from(module, sub)
    return p


def _add_commands_from(module: str, sub) -> None:
    import importlib
    try:
        mod = importlib.import_module(module)
    except ModuleNotFoundError as exc:
        if exc.name != module:
            raise
        return
    for name in dir(mod):
        if name.startswith("add_") and name.endswith("_parser"):
            getattr(mod, name)(sub)


def known_errors() -> tuple[type[BaseException], ...]:
    errors: list[type[BaseException]] = [ScenarioError, OptionError, UsageError, registry.UnknownSolverError]
    try:
        from dp.policy import PolicyFileError  # GPI policy files that do not fit
        errors.append(PolicyFileError)
    except ImportError:
        pass
    return tuple(errors)


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:  # argparse's own errors (exit 2) and --help (exit 0)
        return int(exc.code or 0)
    try:
        return int(args.func(args) or 0)
    except known_errors() as exc:
        print(f"mpc-track: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        print("mpc-track: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
