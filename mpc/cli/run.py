"""``mpc-track run``, ``solvers`` and ``scenario``: one closed-loop run, the registry, the resolved scenario."""

from __future__ import annotations

import argparse
from typing import Any

from .. import registry
from ..controllers.base import Controller
from .options import (
    add_scenario_options,
    add_solver_options,
    controller_options,
    max_step_ms,
    out_dir,
    print_table,
    print_written,
    scenario_from_args,
)
from .suite import add_scenario_export
from .suite import scenario as scenario_command


def add_parser(subparsers: Any) -> None:
    """Add ``run``, ``solvers`` and ``scenario``."""
    run = subparsers.add_parser("run", help="run one controller in closed loop and report its metrics")
    run.add_argument(
        "--solver",
        default="osqp",
        help="a registered solver (see 'mpc-track solvers') or a variant with its options, "
        "e.g. 'osqp[candidates=true]' (its options win over --opt); default osqp",
    )
    add_scenario_options(run)
    add_solver_options(run)
    run.add_argument("--out", metavar="DIR", help="write summary.json, trajectory.csv and trajectory.png here")
    run.add_argument("--no-plot", action="store_true", help="with --out: skip trajectory.png")
    run.add_argument("--animate", metavar="FILE.gif", help="write an animation of the run")
    run.add_argument("--progress", action="store_true", help="show a progress bar")

    solvers = subparsers.add_parser("solvers", help="list the registered solvers and whether each is available")
    solvers.add_argument("--options", metavar="SOLVER", help="list this solver's options: name, default, what it does")

    scenario = subparsers.add_parser(
        "scenario", help="print the resolved scenario (defaults plus file and overrides) as JSON"
    )
    add_scenario_options(scenario)
    add_scenario_export(scenario)
    scenario.add_argument(
        "--list", action="store_true", help="list the bundled scenarios (--scenario NAME reads one), and exit"
    )


def run(args: argparse.Namespace) -> int:
    commands = {"run": run_command, "solvers": solvers_command, "scenario": scenario_or_list}
    return commands[args.command](args)


def scenario_or_list(args: argparse.Namespace) -> int:
    """``scenario --list``: the bundled scenarios, one a line with what each is; else the ``scenario`` command."""
    if not args.list:
        return scenario_command(args)
    from .. import scenarios

    names = scenarios.names()
    width = max(len(n) for n in names)
    for name in names:
        print(f"  {name:<{width}}  {scenarios.description(name)}")
    print("read one with --scenario NAME (a file of that name wins); mpc-track suite --list: the procedural families")
    return 0


def run_command(args: argparse.Namespace) -> int:
    from ..experiments.runner import solver_spec, variant_options
    from ..simulate import simulate

    sc = scenario_from_args(args)
    spec = solver_spec(args.solver)
    options = dict(variant_options(spec, controller_options(args)))
    limit_ms = max_step_ms(args)
    out = out_dir(args.out)
    controller = registry.make_controller(spec.solver, sc, **options)
    result = simulate(
        sc,
        controller,
        noise=not args.no_noise,
        max_step_ms=limit_ms,
        record_plans=bool(args.animate),
        progress=args.progress,
    )
    s = result.summary()
    t = s["step_time_ms"]
    failures = f"{s['solver_failures']}"
    if s["solver_failures"]:
        failures += f" {s['solver_failure_kinds']}, applied: {', '.join(s['fallbacks_applied'])}"
    print(
        f"{spec.label} on '{s['scenario']}', seed {s['seed']}{'' if s['noise'] else ' (no noise)'}, "
        f"{s['steps']} steps, T = {s['horizon']}:"
    )
    print_table(
        [
            ("final_error", f"{s['final_error']:.3f}"),
            ("rms_position_error", f"{s['rms_position_error']:.4f} m"),
            ("max_position_error", f"{s['max_position_error']:.4f} m"),
            ("closed_loop_cost", f"{s['closed_loop_cost']:.2f}"),
            ("min_clearance", f"{s['min_clearance']:.4f} m"),
            ("collisions", f"{s['collisions']}"),
            *_agent_rows(s),
            ("step time", f"median {t['median']:.3f} ms, p95 {t['p95']:.3f} ms, max {t['max']:.3f} ms"),
            ("solver_failures", failures),
            ("total_time", f"{s['total_time_s']:.2f} s"),
        ]
    )
    cut = s["steps_cut"].get("deadline", 0)
    if limit_ms is not None and 2 * cut > result.steps:
        print(
            f"note: the deadline cut {cut} of {result.steps} steps: --max-step-ms {limit_ms:g} is shorter than "
            f"{spec.label}'s usual step here (run without it to see that step's median), so most plans were cut"
        )
    if out is not None:
        from ..io import write_run

        print_written(write_run(result, out, plot=not args.no_plot))
    if args.animate:
        from ..animate import animate_run

        print(f"wrote {animate_run(result, args.animate)}")
    return 0


def solvers_command(args: argparse.Namespace) -> int:
    if args.options:
        entry = registry.get(args.options)
        fixed = dict(entry.defaults)
        cls: type[Controller] = entry.controller_class()
        groups = {
            group: [(name, repr(fixed.get(name, default)), doc) for name, default, doc in rows]
            for group, rows in cls.Options.groups().items()
        }
        rows = [row for group in groups.values() for row in group]
        name_width = max((len(r[0]) for r in rows), default=0)
        default_width = max((len(r[1]) for r in rows), default=0)
        print(f"{entry.name}: options (--opt KEY=VALUE, or {entry.name}[KEY=VALUE,...] in a list of solvers)")
        for group, members in groups.items():
            print(f"\n  {group}:")
            for name, default, doc in members:
                print(f"    {name:<{name_width}}  {default:<{default_width}}  {doc}")
        aliases = cls.Options.all_aliases()
        if aliases:
            renamed = ", ".join(f"{old} -> {new}" for old, new in sorted(aliases.items()))
            print(f"\n  renamed (the old names still read, with a warning, until 0.3.0): {renamed}")
        return 0
    entries = registry.entries()
    width = max(len(e.name) for e in entries)
    for e in entries:
        state = "available" if e.available else f"missing {', '.join(e.missing())}"
        print(f"  {e.name:<{width}}  {state:<10}  {e.description}")
    return 0


def _agent_rows(s: dict) -> list[tuple[str, str]]:
    """The summary's moving-agent rows (none for a run without agents): contacts, those begun while the robot
    moved, the steps in contact and the least gap to an agent's edge."""
    if "agent_contacts" not in s:
        return []
    return [
        (
            "agent_contacts",
            f"{s['agent_contacts']} ({s['agent_contacts_moving']} while moving; {s['agent_collisions']} steps)",
        ),
        ("min_agent_distance", f"{s['min_agent_distance']:.4f} m"),
    ]
