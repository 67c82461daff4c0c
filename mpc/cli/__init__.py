"""``mpc-track``: run, list, compare and sweep the tracking controllers, and solve GPI policies, from the shell.

Each command group is a module with ``add_parser(subparsers)``, which adds its
commands, and ``run(args) -> int``, which runs the one parsed; :data:`COMMAND_MODULES`
lists them, in the order ``--help`` shows them.  Bad input (a scenario key, an option,
a solver name, a flag) is reported by :func:`main` alone: one line naming what is
wrong, exit status 2, no traceback.
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys
from collections.abc import Sequence
from typing import NoReturn

from ..errors import MpcTrackError
from .options import UsageError

__all__ = ["COMMAND_MODULES", "EXIT_USAGE", "UsageError", "build_parser", "draw_to_files", "main"]

EXIT_USAGE = 2
PROG = "mpc-track"

#: the command groups, each a module with ``add_parser(subparsers)`` and ``run(args) -> int``
COMMAND_MODULES = (
    "mpc.cli.run",  # run, solvers, scenario
    "mpc.cli.experiments",  # compare, oracle, sweep
    "mpc.cli.gpi",  # gpi solve, gpi info
    "mpc.cli.suite",  # suite (and the scenario command's --family/--instance/--write)
    "mpc.cli.results",  # results: says where the published results are made (the lab)
)


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> NoReturn:  # one line, not the whole usage block
        self.exit(EXIT_USAGE, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def build_parser() -> argparse.ArgumentParser:
    """The parser of every command; each parsed namespace carries its group's module as ``command_module``."""
    p = _Parser(prog=PROG, description="Track a reference among obstacles with MPC (IPOPT, OSQP) or DP (GPI).")
    sub = p.add_subparsers(dest="command", parser_class=_Parser, metavar="COMMAND")
    sub.required = True
    for name in COMMAND_MODULES:
        module = importlib.import_module(name)
        before = set(sub.choices)
        module.add_parser(sub)
        for command in set(sub.choices) - before:
            sub.choices[command].set_defaults(command_module=module)
    return p


def main(argv: Sequence[str] | None = None) -> int:
    """Parse ``argv`` (default: ``sys.argv[1:]``), run the command, return its exit status."""
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:  # argparse's own errors (exit 2, one line) and --help (exit 0)
        return int(exc.code or 0)
    draw_to_files()
    try:
        return int(args.command_module.run(args) or 0)
    except MpcTrackError as exc:
        message = " ".join(str(exc).split("\n"))
        print(f"{PROG}: error: {message}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        print(f"{PROG}: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:  # the reader went away (``mpc-track solvers | head``): stop quietly, as Unix tools do
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())  # so that the interpreter's own flush at exit does not fail again
        return 141


def draw_to_files() -> None:
    """The CLI only writes figures to files: a backend without a display (the library never picks one)."""
    if "matplotlib" in sys.modules:
        import matplotlib

        matplotlib.use("Agg")
    else:  # read when matplotlib is first imported: no import (0.2 s) for commands that draw nothing
        os.environ["MPLBACKEND"] = "Agg"
