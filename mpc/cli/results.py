"""``mpc-track results``: where the published results are made.

The results page (every published table, figure and README snippet) is made by the lab, which lives in
the repository's checkout beside the toolkit and is not installed with it: ``python -m lab results --out
docs/results`` from a checkout.  This command says so in one line and exits with status 2, with any of
the lab's flags.
"""

from __future__ import annotations

import argparse
import sys
from typing import Any

#: the one line the command prints
WHERE = (
    "the results page is made by the lab, from a checkout of the repository: python -m lab results --out "
    "docs/results (same flags: --quick, --parts, --workers, --readme, --docs, --list, --render-only)"
)


def add_parser(subparsers: Any) -> None:
    """Add ``results``.

    Parameters
    ----------
    subparsers : argparse._SubParsersAction
        The ``mpc-track`` parser's subcommands.
    """
    p = subparsers.add_parser(
        "results", help="where the published results are made (the lab, from a checkout)", description=WHERE
    )
    for flag in ("--out", "--parts", "--workers"):  # the lab's flags, taken so that the one line is what is said
        p.add_argument(flag, help=argparse.SUPPRESS)
    p.add_argument("--readme", nargs="*", help=argparse.SUPPRESS)
    for flag in ("--quick", "--docs", "--fresh", "--render-only", "--list"):
        p.add_argument(flag, action="store_true", help=argparse.SUPPRESS)


def run(args: argparse.Namespace) -> int:
    """The ``results`` command: :data:`WHERE`, exit status 2.

    Parameters
    ----------
    args : argparse.Namespace
        The parsed flags (ignored).

    Returns
    -------
    int
        2.
    """
    print(f"mpc-track results: {WHERE}", file=sys.stderr)
    return 2
