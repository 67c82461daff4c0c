"""The options several commands share, and their checks: scenario, solver options, ``--out``, ``--max-step-ms``.

A check that fails raises :class:`UsageError` (or the library's error it meets), which
:func:`mpc.cli.main` prints as one line with exit status 2.
"""

from __future__ import annotations

import argparse
import os
import tempfile
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from ..errors import MpcTrackError, ScenarioError
from ..scenario import Scenario, load_scenario


class UsageError(MpcTrackError, ValueError):
    """Bad command-line input that no library function checks (a flag's form, an output path)."""


def add_scenario_options(p: argparse.ArgumentParser) -> None:
    """Options that pick and override a scenario; :func:`scenario_from_args` reads them."""
    g = p.add_argument_group("scenario")
    g.add_argument(
        "--scenario",
        metavar="FILE|NAME",
        help="TOML scenario file, or a bundled one by name (scenario --list); missing keys keep the default",
    )
    g.add_argument("--seed", type=int, help="noise seed (default: the scenario's, 10)")
    g.add_argument("--steps", type=int, help="number of control steps (default 240)")
    g.add_argument("--no-noise", action="store_true", help="run without motion noise")
    g.add_argument("--horizon", type=int, metavar="T", help="MPC horizon")
    g.add_argument("--Q", type=float, help="position weight (a multiple of the identity)")
    g.add_argument("--q", type=float, help="heading weight")
    g.add_argument("--R", type=float, help="control weight (a multiple of the identity)")
    g.add_argument("--margin", type=float, help="obstacle safety margin [m]")


def add_solver_options(p: argparse.ArgumentParser) -> None:
    """``--max-step-ms``, ``--sqp-iters``, ``--policy``, ``--terminal``, ``--guide``, ``--risk``, ``--shield`` and
    ``--opt``; :func:`controller_options` reads them."""
    g = p.add_argument_group("solver options")
    g.add_argument(
        "--max-step-ms",
        type=float,
        metavar="MS",
        help="each step's deadline: osqp, ipopt and fatrop stop their solver at it (answering within MS + 0.5 ms), "
        "the others fall back to the previous plan after an overrun",
    )
    g.add_argument("--sqp-iters", type=int, metavar="N", help="convex CEC: linearise up to N times per step (1 = RTI)")
    g.add_argument(
        "--policy",
        metavar="FILE.npz",
        help="a solved GPI policy: gpi's, and the MPCs' GPI services' (--terminal gpi, --guide gpi); "
        "default: the cached solve for the scenario",
    )
    g.add_argument(
        "--terminal",
        metavar="NAME",
        help="the MPCs' terminal cost: quadratic (l_T, the default) or gpi (the scenario's GPI value)",
    )
    g.add_argument(
        "--guide",
        metavar="NAME",
        help="what the MPCs linearise around each step: none (their own plan, shifted; the default) or gpi "
        "(the GPI policy's plan from the measured state)",
    )
    g.add_argument(
        "--risk",
        metavar="P",
        help="CECs: chance constraints, per-stage violation probability in (0, 0.5) (default 0.005); "
        "'none': off, the fixed safety margin",
    )
    add_shield_option(g)
    add_opt_option(g)


def add_shield_option(g: Any) -> None:
    """``--shield NAME``: every controller's safety shield (:mod:`mpc.controllers.shield`)."""
    g.add_argument(
        "--shield",
        metavar="NAME",
        help="every controller: a safety shield on the applied control, 'dp' (the GPI grid's failure probability) "
        "or 'none' (default); tune it with --opt shield_eps=P, shield_slack=P, shield_horizon=H",
    )


def add_opt_option(g: Any) -> None:
    """``--opt KEY=VALUE`` (repeatable); :func:`opt_values` reads it."""
    g.add_argument(
        "--opt",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="any other controller option (repeatable), e.g. --opt tol=1e-8",
    )


def opt_values(items: Sequence[str]) -> dict[str, Any]:
    """``--opt KEY=VALUE`` items as keyword options (values through :func:`parse_value`)."""
    opts: dict[str, Any] = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not key:
            raise UsageError(f"--opt {item!r}: expected KEY=VALUE, e.g. --opt tol=1e-8")
        opts[key.strip().replace("-", "_")] = parse_value(value)
    return opts


def scenario_from_args(args: argparse.Namespace, base: Scenario | None = None) -> Scenario:
    """The scenario file (or ``base``, or the default) with the overrides given on the command line."""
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
    """Command-line text as a value: ``true``/``false``, ``none``/``null``, an int, a float, else the text."""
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
    """Keyword options for the controller from ``--opt KEY=VALUE``, ``--sqp-iters``, ``--policy``, ``--terminal``,
    ``--guide``, ``--shield`` and ``--risk``."""
    opts = opt_values(args.opt)
    if args.sqp_iters is not None:
        if args.sqp_iters < 1:
            raise UsageError(f"--sqp-iters: must be >= 1, got {args.sqp_iters}")
        opts["sqp_iters"] = args.sqp_iters
    if args.policy is not None:
        opts["policy"] = args.policy
    for name in ("terminal", "guide", "shield"):
        if getattr(args, name, None) is not None:
            opts[name] = getattr(args, name)
    if getattr(args, "risk", None) is not None:  # a number, or None for 'none' (off)
        opts["risk"] = risk_value(args.risk)
    return opts


def risk_value(text: str) -> float | None:
    """``--risk``: a number in ``(0, 0.5)`` or ``none`` (off); NaN, other numbers and text refused."""
    value = parse_value(text)
    if value is None:
        return None
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not 0.0 < value < 0.5:
        raise UsageError(
            f"--risk: must be a number in (0, 0.5) (a per-stage violation probability) or none, got {text!r}"
        )
    return float(value)


def out_dir(path: str | None) -> Path | None:
    """``--out`` as a folder path that can be created or written (None when not given), checked before
    anything runs; nothing is created."""
    if not path:
        return None
    out = Path(path)
    if out.exists() and not out.is_dir():
        raise UsageError(f"--out {out}: exists and is not a folder; give a folder path")
    probe = out
    while not probe.exists() and probe.parent != probe:
        probe = probe.parent
    if not probe.is_dir():
        raise UsageError(f"--out {out}: {probe} is a file, so no folder can be made there; give a folder path")
    try:  # a real try (permissions alone do not tell, e.g. for root or on /proc), removed at once
        os.rmdir(tempfile.mkdtemp(prefix=".mpc-track-probe-", dir=probe))
    except OSError as exc:
        raise UsageError(
            f"--out {out}: cannot write in {probe} ({exc.strerror}); give a folder you can write to"
        ) from None
    return out


def max_step_ms(args: argparse.Namespace) -> float | None:
    """``--max-step-ms``, refused unless above the stated overhead of an honoured deadline (nan refused too)."""
    from ..controllers.budget import DEADLINE_OVERHEAD_MS

    if args.max_step_ms is not None and not args.max_step_ms > DEADLINE_OVERHEAD_MS:
        raise UsageError(
            f"--max-step-ms: must be > {DEADLINE_OVERHEAD_MS:g} (the overhead a step may take beyond "
            f"its deadline), got {args.max_step_ms:g}"
        )
    limit: float | None = args.max_step_ms
    return limit


def print_table(rows: Sequence[tuple[str, str]]) -> None:
    """Two aligned columns, indented by two spaces."""
    width = max(len(k) for k, _ in rows)
    for k, v in rows:
        print(f"  {k:<{width}}  {v}")


def print_written(files: dict[str, Path]) -> None:
    """The ``wrote a, b, c`` line after a command's files are written."""
    print("wrote " + ", ".join(str(p) for p in files.values()))
