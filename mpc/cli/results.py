"""``mpc-track results``: regenerate every published table, figure and README snippet in one command.

Every flag is checked before anything runs or is written: an unknown part (one line naming the
known ones), a bad ``--workers``, an ``--out`` that is a file or cannot be written, a ``--readme``
that is not a file.  The page is ``OUT/index.md`` (stamped with the commit, machine, versions and
settings), with ``OUT/results.json`` and each part's files under ``OUT/<part>/``; a part that
fails is reported in its section and the exit status is 1.
"""

from __future__ import annotations

import argparse
from typing import Any

from .options import UsageError, out_dir


def _register() -> None:
    """The parts: the core's and the plugins' (mpc.plugins), registered when first listed."""
    from mpc.results import parts

    parts()


def add_parser(subparsers: Any) -> None:
    """Add ``results``.

    Parameters
    ----------
    subparsers : argparse._SubParsersAction
        The ``mpc-track`` parser's subcommands.
    """
    p = subparsers.add_parser(
        "results",
        help="regenerate every published result (the README's tables) into one stamped page",
        description="Runs each part (one per published table) and writes OUT/index.md, OUT/results.json and "
        "the figures under OUT/<part>/.  --quick runs a small version of every part (a seed or two, short runs); "
        "--list names the parts.  --readme FILE replaces the text between <!-- results:NAME --> and "
        "<!-- /results:NAME --> in FILE with the snippet NAME.",
    )
    p.add_argument("--out", metavar="DIR", help="the page's folder (required unless --list)")
    p.add_argument("--quick", action="store_true", help="a small version of every part, to check that all runs")
    p.add_argument("--parts", metavar="A,B", help="only these parts (default: all), e.g. --parts compare,horizon")
    p.add_argument(
        "--workers", type=int, default=1, metavar="N", help="worker processes for the parts without timing tables"
    )
    p.add_argument("--readme", metavar="FILE", help="fill the <!-- results:NAME --> markers of this file")
    p.add_argument(
        "--fresh",
        action="store_true",
        help="with --parts: write a page of these parts only (default: keep the other parts' sections of the "
        "page in --out, made by an earlier run of the same mode, each with its own stamp)",
    )
    p.add_argument("--list", action="store_true", help="list the parts and the README snippets, and exit")


def run(args: argparse.Namespace) -> int:
    """The ``results`` command.

    Parameters
    ----------
    args : argparse.Namespace
        The parsed flags.

    Returns
    -------
    int
        0, or 1 when a part failed (bad input raises :class:`UsageError`: exit 2).
    """
    _register()
    from ..results import check_readme, parts, replace_snippets, run_results, select_parts, snippets
    from ..results.core import ResultsError

    if args.list:
        width = max(len(p.name) for p in parts())
        for part in parts():
            print(f"  {part.name:<{width}}  {part.title}" + (f" ({part.summary})" if part.summary else ""))
        offered = [n for part in parts() for n in part.offers] + [s.name for s in snippets()]
        print("README snippets (<!-- results:NAME --> markers): " + ", ".join(offered))
        return 0
    try:
        selected = select_parts(args.parts)
    except ResultsError as exc:
        raise UsageError(f"--parts {args.parts}: {exc}") from None
    if args.workers < 1:
        raise UsageError(f"--workers: must be >= 1, got {args.workers}")
    if not args.out:
        raise UsageError("--out: give the folder to write the page in, e.g. --out results")
    out = out_dir(args.out)
    assert out is not None
    readme = check_readme(args.readme) if args.readme else None

    def report(record: Any) -> None:  # one line per part as it finishes
        state = "ok" if record.ok else f"FAILED: {record.error}"
        print(f"  {record.part.name:<14} {record.wall_s:7.1f} s  {state}", flush=True)

    mode = "quick" if args.quick else "full"
    print(f"results ({mode}, {len(selected)} part{'s' if len(selected) > 1 else ''}) -> {out}", flush=True)
    # --parts on a page made before: the other parts' sections stay, with their own stamps (--fresh: not)
    keep = [] if args.fresh or args.parts is None else [p for p in parts() if p not in selected]
    result = run_results(selected, out, quick=args.quick, workers=args.workers, on_part=report, keep=keep)
    total = sum(r.wall_s for r in result.records)
    print(f"wrote {result.files['index']}, {result.files['json']} ({total:.1f} s in all)")
    if readme is not None:
        for line in replace_snippets(readme, result.snippets()):
            print(line)
    return 0 if result.ok else 1
