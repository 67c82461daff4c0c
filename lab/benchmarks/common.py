"""What the benchmarks share: the argument parser, seeds, steps, solver lists, markdown output, the entry point.

Each benchmark is a module run from the checkout's root, ``python -m lab.benchmarks.NAME --help``;
``MPC_EXAMPLE_STEPS`` (as for the examples) shortens every run, each ``--steps`` defaulting to it.
"""

from __future__ import annotations

import argparse
import os
from collections.abc import Sequence


def env_steps(default: int | None = None) -> int | None:
    """The run length from ``MPC_EXAMPLE_STEPS``, else ``default``.

    Parameters
    ----------
    default : int, optional
        The length without the variable (None: each scenario's own).

    Returns
    -------
    int or None
        Steps.
    """
    text = os.environ.get("MPC_EXAMPLE_STEPS")
    return int(text) if text else default


def parser(doc: str | None) -> argparse.ArgumentParser:
    """An argument parser whose description is the script's docstring.

    Parameters
    ----------
    doc : str or None
        The script's ``__doc__``.

    Returns
    -------
    argparse.ArgumentParser
        The parser.
    """
    return argparse.ArgumentParser(description=doc, formatter_class=argparse.RawDescriptionHelpFormatter)


def add_steps(p: argparse.ArgumentParser, default: int | None = None) -> None:
    """``--steps N`` (default ``MPC_EXAMPLE_STEPS``, else ``default``).

    Parameters
    ----------
    p : argparse.ArgumentParser
        The parser.
    default : int, optional
        The length without ``MPC_EXAMPLE_STEPS``.
    """
    p.add_argument("--steps", type=int, default=env_steps(default), help="shorten every run to this many steps")


def add_seeds(p: argparse.ArgumentParser, seeds: int, first: int, first_flag: str = "--first-seed") -> None:
    """``--seeds N`` and the first seed's flag.

    Parameters
    ----------
    p : argparse.ArgumentParser
        The parser.
    seeds, first : int
        Their defaults.
    first_flag : str
        The first seed's flag (the scripts' historical names differ).
    """
    p.add_argument("--seeds", type=int, default=seeds, help="number of seeds (default: %(default)s)")
    p.add_argument(first_flag, type=int, default=first, help="the first seed (default: %(default)s)")


def solver_list(text: str) -> list[str]:
    """A comma-separated solver list (commas inside brackets kept), as variant labels.

    Parameters
    ----------
    text : str
        E.g. ``"osqp,osqp[step_qps=4,step_iters=600]"``.

    Returns
    -------
    list of str
        The labels.
    """
    from mpc.experiments import resolve_solvers

    return resolve_solvers(text)


def print_blocks(*blocks: str | Sequence[str]) -> None:
    """Print markdown blocks separated by blank lines.

    Parameters
    ----------
    *blocks : str or sequence of str
        Tables, readings, or :attr:`lab.results.PartOutput.blocks`.
    """
    flat = [b for item in blocks for b in ([item] if isinstance(item, str) else item) if b]
    print("\n\n".join(b.strip() for b in flat), flush=True)
