"""``python -m lab results``: regenerate every published table, figure and snippet in one command, from a checkout.

Every flag is checked before anything runs or is written: an unknown part (one line naming the known ones),
a bad ``--workers``, an ``--out`` that is a file or cannot be written, a ``--readme`` file that does not
exist.  The page is ``OUT/index.md`` (stamped with the commit, machine, versions and settings), with
``OUT/results.json`` (each part's numbers and their rendering) and each part's files under ``OUT/<part>/``;
a part that fails is reported in its section and the exit status is 1.  ``--render-only`` writes the page
and the snippets again from ``OUT/results.json`` alone, with the current code, and runs no study.
Bad input is one line on stderr and exit status 2, as ``mpc-track``'s.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any, NoReturn

from mpc.cli import EXIT_USAGE
from mpc.cli.options import UsageError, out_dir
from mpc.errors import MpcTrackError

PROG = "python -m lab"
#: the checkout this lab belongs to (it is not installed: it lives beside mpc/ and dp/)
ROOT = Path(__file__).resolve().parents[1]


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> NoReturn:  # one line, not the whole usage block
        self.exit(EXIT_USAGE, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def build_parser() -> argparse.ArgumentParser:
    """The lab's parser: the ``results`` command."""
    p = _Parser(prog=PROG, description="The lab: the published results of mpc-track, made from a checkout.")
    sub = p.add_subparsers(dest="command", parser_class=_Parser, metavar="COMMAND")
    sub.required = True
    r = sub.add_parser(
        "results",
        help="regenerate every published result (the README's and the docs' tables) into one stamped page",
        description="Runs each part (one per section of the page) and writes OUT/index.md, OUT/results.json and "
        "the figures under OUT/<part>/.  --quick runs a small version of every part (a seed or two, short runs); "
        "--list names the parts.  --readme FILE... (or --docs) replaces the text between <!-- results:NAME --> and "
        "<!-- /results:NAME --> in those files with the snippet NAME.  --render-only renders the page and the "
        "snippets again from OUT/results.json, running nothing.",
    )
    r.add_argument("--out", metavar="DIR", help="the page's folder (required unless --list)")
    r.add_argument("--quick", action="store_true", help="a small version of every part, to check that all runs")
    r.add_argument("--parts", metavar="A,B", help="only these parts (default: all), e.g. --parts compare,horizon")
    r.add_argument(
        "--workers", type=int, default=1, metavar="N", help="worker processes for the parts without timing tables"
    )
    r.add_argument("--readme", metavar="FILE", nargs="+", help="fill the <!-- results:NAME --> markers of these files")
    r.add_argument(
        "--docs", action="store_true", help="fill the markers of README.md and every docs/ page (but the results')"
    )
    r.add_argument(
        "--fresh",
        action="store_true",
        help="with --parts: write a page of these parts only (default: keep the other parts of the page in --out, "
        "computed by an earlier run of the same mode, each with its own stamp, rendered again from their numbers)",
    )
    r.add_argument(
        "--render-only",
        action="store_true",
        help="render OUT/index.md and the snippets again from OUT/results.json; no study runs",
    )
    r.add_argument("--list", action="store_true", help="list the parts and the snippets, and exit")
    return p


def _list() -> int:
    from .parts import parts, snippets

    width = max(len(p.name) for p in parts())
    for part in parts():
        print(f"  {part.name:<{width}}  {part.title}" + (f" ({part.summary})" if part.summary else ""))
    offered = [n for part in parts() for n in part.offers] + [s.name for s in snippets()]
    print("snippets (<!-- results:NAME --> markers): " + ", ".join(offered))
    return 0


def _files(args: argparse.Namespace) -> list[Path]:
    """The markdown files whose markers to fill (``--readme`` and ``--docs``), each checked now."""
    from .results import check_markdown_file, doc_pages

    named = [check_markdown_file(f, "--readme") for f in args.readme or ()]
    pages = [check_markdown_file(f, "--docs") for f in doc_pages(ROOT)] if args.docs else []
    return list(dict.fromkeys([*named, *pages]))


def results(args: argparse.Namespace) -> int:
    """The ``results`` command.

    Parameters
    ----------
    args : argparse.Namespace
        The parsed flags.

    Returns
    -------
    int
        0, or 1 when a part failed (bad input raises :class:`~mpc.cli.options.UsageError`: exit 2).
    """
    from .parts import parts, select_parts
    from .results import ResultsError, render_only, replace_snippets, run_results

    if args.list:
        return _list()
    try:
        selected = select_parts(args.parts)
    except ResultsError as exc:
        raise UsageError(f"--parts {args.parts}: {exc}") from None
    if args.workers < 1:
        raise UsageError(f"--workers: must be >= 1, got {args.workers}")
    if not args.out:
        raise UsageError("--out: give the folder to write the page in, e.g. --out docs/results")
    files = _files(args)
    if args.render_only:
        if args.quick or args.fresh:
            raise UsageError("--render-only: renders the page in --out as it is; drop --quick and --fresh")
        result = render_only(Path(args.out), None if args.parts is None else selected)
        for note in result.notes:
            print(note)
        print(f"rendered {result.files['index']}, {result.files['json']} from its numbers")
    else:
        out = out_dir(args.out)
        assert out is not None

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
    offered = result.snippets()
    for path in files:
        for line in replace_snippets(path, offered):
            print(line)
    return 0 if result.ok else 1


def main(argv: Sequence[str] | None = None) -> int:
    """Parse ``argv`` (default: ``sys.argv[1:]``), run the command, return its exit status.

    Parameters
    ----------
    argv : sequence of str, optional
        The arguments.

    Returns
    -------
    int
        The exit status (2 for bad input, one line on stderr).
    """
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:
        return int(exc.code or 0)
    from mpc.cli import draw_to_files

    draw_to_files()
    try:
        return results(args)
    except MpcTrackError as exc:
        print(f"{PROG}: error: {' '.join(str(exc).splitlines())}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        print(f"{PROG}: interrupted", file=sys.stderr)
        return 130
