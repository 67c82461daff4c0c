"""The results framework's pieces: a part, what it renders, the context it runs in, and the registry.

A :class:`Part` is one section of the results page, in two steps: :attr:`Part.compute` runs its studies in a
:class:`Context` (quick or full, the output folder, the worker processes it may use) and returns its numbers
as a JSON-able dict (the figures it draws go under ``out/<part>/``); :attr:`Part.render` turns those numbers,
and nothing else, into a :class:`PartOutput`: markdown blocks (each table with a reading generated from its
numbers), the figures it shows, the commands that reproduce it alone, and the snippets it offers to the
README and the docs.  ``results.json`` keeps each part's numbers, so the page and every snippet can be
rendered again from it alone (``python -m lab results --render-only``).

The page order is listed once, in :mod:`lab.parts`, which also keeps the registry (:func:`lab.parts.parts`);
composed snippets, built from the numbers of several parts, are :class:`Snippet` objects a part module lists
beside its part.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from mpc.errors import MpcTrackError


class ResultsError(MpcTrackError, ValueError):
    """A results setting is invalid (an unknown part, a file whose snippets cannot be rewritten)."""


@dataclass(frozen=True)
class Context:
    """Where and how a part runs."""

    quick: bool
    """A small version of every table (a seed or two, short runs), for tests and a first look."""
    out: Path
    """The page's folder; a part writes its files under ``out/<part>``."""
    workers: int = 1
    """Local worker processes a part may use for runs whose step times it does not publish."""
    part: str = ""
    """The name of the part running (set by the runner)."""

    @property
    def folder(self) -> Path:
        """``out/<part>``: where the part writes its figures and tables (not created here)."""
        return self.out / self.part if self.part else self.out

    def for_part(self, name: str) -> Context:
        """This context for the part ``name``.

        Parameters
        ----------
        name : str
            The part's name.

        Returns
        -------
        Context
            A copy with :attr:`part` set.
        """
        return replace(self, part=name)

    def pick(self, full: Any, quick: Any) -> Any:
        """``quick`` in a quick run, else ``full``.

        Parameters
        ----------
        full, quick : Any
            The two settings.

        Returns
        -------
        Any
            The one for this run.
        """
        return quick if self.quick else full


@dataclass(frozen=True)
class PartOutput:
    """What a part's :attr:`~Part.render` makes of its numbers: markdown only."""

    blocks: tuple[str, ...]
    """Markdown blocks in page order: tables, each followed by its reading."""
    commands: tuple[str, ...]
    """The command(s) a user types to reproduce the tables alone, with the run's settings."""
    figures: tuple[Path, ...] = ()
    """Figures shown, under ``out/<part>/`` (drawn by :attr:`~Part.compute`)."""
    snippets: Mapping[str, str] = field(default_factory=dict)
    """Snippets this part offers: name -> markdown (``<!-- results:NAME -->`` markers in the README and docs)."""


#: a part's numbers: what :attr:`Part.compute` returns and ``results.json`` keeps (JSON-able)
Data = Mapping[str, Any]


@dataclass(frozen=True)
class Part:
    """One section of the results page."""

    name: str
    """Its name on the command line (``--parts compare``) and its folder under ``out``."""
    title: str
    """The section's title."""
    compute: Callable[[Context], Data]
    """Run its studies: ``compute(ctx) -> data`` (JSON-able; figures drawn under ``ctx.folder``)."""
    render: Callable[[Data, Context], PartOutput]
    """Its section from its numbers alone: ``render(data, ctx) -> PartOutput`` (no study runs)."""
    summary: str = ""
    """One line on what it measures (``python -m lab results --list``)."""
    offers: tuple[str, ...] = ()
    """The names of the snippets its :attr:`render` offers."""


@dataclass(frozen=True)
class Snippet:
    """A snippet built from the numbers of several parts."""

    name: str
    parts: tuple[str, ...]
    """The parts it needs (all must have run without error)."""
    build: Callable[[Mapping[str, Data]], str]
    """``build({part: data}) -> markdown``."""


def leaders(values: Mapping[str, float], *, low: bool = True) -> str:
    """The names sharing the lowest (``low``) or highest value, joined with ``and``.

    Parameters
    ----------
    values : mapping
        Name -> value.
    low : bool
        Lowest (default) or highest.

    Returns
    -------
    str
        ``"a"``, ``"a and b"``, or ``"all"`` when every name ties (and there are several).
    """
    best = (min if low else max)(values.values())
    names = [k for k, v in values.items() if v == best]
    if len(names) == len(values) > 1:
        return "all"
    return " and ".join(names)


# ----------------------------------------------------------------------------- markdown and numbers
def table(headers: Sequence[str], rows: Sequence[Sequence[Any]]) -> str:
    """A markdown table.

    Parameters
    ----------
    headers : sequence of str
        Column titles.
    rows : sequence of sequences
        Cells, converted with ``str``.

    Returns
    -------
    str
        The table's lines, without a trailing newline.
    """
    lines = ["| " + " | ".join(headers) + " |", "|" + "---|" * len(headers)]
    lines += ["| " + " | ".join(str(c) for c in row) + " |" for row in rows]
    return "\n".join(lines)


def block(markdown_table: str, reading: str, caption: str = "") -> str:
    """A table with its caption above and its one-paragraph reading below.

    Parameters
    ----------
    markdown_table : str
        The table.
    reading : str
        What the numbers say (generated from them).
    caption : str, optional
        A line above the table.

    Returns
    -------
    str
        The block's markdown.
    """
    return "\n\n".join(s for s in (caption, markdown_table, reading) if s)


def pct(a: float, b: float) -> str:
    """``a`` relative to ``b`` as a signed percentage (``+1.2 %``), or ``n/a``.

    Parameters
    ----------
    a, b : float
        The value and the one it is compared with.

    Returns
    -------
    str
        The text.
    """
    if not (math.isfinite(a) and math.isfinite(b)) or b == 0:
        return "n/a"
    return f"{100.0 * (a / b - 1.0):+.1f} %"


def ratio(a: float, b: float, digits: int = 2) -> str:
    """``a / b`` as ``1.23x``, or ``n/a``.

    Parameters
    ----------
    a, b : float
        Numerator and denominator.
    digits : int
        Decimals.

    Returns
    -------
    str
        The text.
    """
    if not (math.isfinite(a) and math.isfinite(b)) or b == 0:
        return "n/a"
    return f"{a / b:.{digits}f}x"


def seeds_text(seeds: Sequence[int]) -> str:
    """``10-29`` for consecutive seeds, else the list.

    Parameters
    ----------
    seeds : sequence of int
        The seeds.

    Returns
    -------
    str
        The text.
    """
    s = list(seeds)
    if len(s) > 1 and s == list(range(s[0], s[0] + len(s))):
        return f"{s[0]}-{s[-1]}"
    return ", ".join(map(str, s))


def quote(label: str) -> str:
    """A solver list or label as the shell needs it: in double quotes when it has brackets.

    Parameters
    ----------
    label : str
        The text.

    Returns
    -------
    str
        The text, quoted if needed.
    """
    return f'"{label}"' if any(ch in label for ch in "[]{} ") else label
