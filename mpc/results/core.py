"""The results framework's pieces: a part, what it returns, the context it runs in, and the registry.

A :class:`Part` is one published table (or a few that one command makes): it runs in a
:class:`Context` (quick or full, the output folder, the worker processes it may use) and
returns a :class:`PartOutput`: markdown blocks (each table with a reading generated from
its numbers), the figures it wrote under ``out/<part>/``, the commands that reproduce it
alone, the numbers as a JSON-able dict, and the README snippets it offers.

Parts are registered in page order (:func:`register_part`, :func:`parts`); composed
snippets, built from the outputs of several parts, with :func:`register_snippet`.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from ..errors import MpcTrackError
from ..plugins import load_plugins


class ResultsError(MpcTrackError, ValueError):
    """A results setting is invalid (an unknown part, a README file that cannot be rewritten)."""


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
    """What a part produced."""

    blocks: tuple[str, ...]
    """Markdown blocks in page order: tables, each followed by its reading."""
    commands: tuple[str, ...]
    """The command(s) a user types to reproduce the tables alone, with this run's settings."""
    data: Mapping[str, Any] = field(default_factory=dict)
    """The numbers behind the tables (JSON-able)."""
    figures: tuple[Path, ...] = ()
    """Figures written under ``out/<part>/``."""
    snippets: Mapping[str, str] = field(default_factory=dict)
    """README snippets this part offers: name -> markdown (``<!-- results:NAME -->`` markers)."""


@dataclass(frozen=True)
class Part:
    """One section of the results page."""

    name: str
    """Its name on the command line (``--parts compare``) and its folder under ``out``."""
    title: str
    """The section's title."""
    run: Callable[[Context], PartOutput]
    """Run it: ``run(ctx) -> PartOutput``."""
    summary: str = ""
    """One line on what it measures (``mpc-track results --list``)."""
    offers: tuple[str, ...] = ()
    """The names of the README snippets its output offers."""


@dataclass(frozen=True)
class Snippet:
    """A README snippet built from the outputs of several parts."""

    name: str
    parts: tuple[str, ...]
    """The parts it needs (all must have run without error)."""
    build: Callable[[Mapping[str, PartOutput]], str]


_PARTS: list[tuple[Part, str | None]] = []  # (part, the part it follows), in registration order
_SNIPPETS: dict[str, Snippet] = {}
_LOADERS: list[Callable[[], object]] = []  # what registers parts when first asked (the core's own, mpc.results)


def add_loader(load: Callable[[], object]) -> None:
    """Call ``load()`` (once) before the parts are first listed: how the core parts' module registers itself
    without this module importing it."""
    _LOADERS.append(load)


def _load() -> None:
    while _LOADERS:
        _LOADERS.pop(0)()
    load_plugins()


def register_part(part: Part, *, after: str | None = None) -> Part:
    """Add ``part`` to the page: after the part named ``after`` (where that is registered), else at the end.

    A plugin (:mod:`mpc.plugins`) registers its parts when it is loaded, which may be before the core's
    parts are; the order is settled when :func:`parts` is asked.

    Parameters
    ----------
    part : Part
        The part; one registered under the same name is replaced in its place.
    after : str, optional
        The name of the part it follows on the page.

    Returns
    -------
    Part
        ``part``.
    """
    names = [p.name for p, _ in _PARTS]
    if part.name in names:
        _PARTS[names.index(part.name)] = (part, after)
    else:
        _PARTS.append((part, after))
    return part


def parts() -> list[Part]:
    """The registered parts (the plugins' included), in page order.

    Returns
    -------
    list of Part
        A new list.
    """
    _load()
    names = {p.name for p, _ in _PARTS}
    out = [p for p, after in _PARTS if after is None or after not in names]
    pending = [(p, after) for p, after in _PARTS if after is not None and after in names]
    while pending:  # each after its anchor, in registration order (an anchor may itself be pending)
        placed = [name.name for name in out]
        ready = [(p, a) for p, a in pending if a in placed]
        if not ready:  # a cycle of anchors: the rest at the end
            out += [p for p, _ in pending]
            break
        for p, a in ready:
            out.insert([q.name for q in out].index(a) + 1, p)
        pending = [item for item in pending if item not in ready]
    return out


def select_parts(names: str | Sequence[str] | None) -> list[Part]:
    """The parts named (comma-separated text or a list), in page order; ``None`` or ``all``: every part.

    Parameters
    ----------
    names : str or sequence of str or None
        Part names.

    Returns
    -------
    list of Part
        The selected parts, in page order.

    Raises
    ------
    ResultsError
        For an unknown name (the message lists the known ones) or an empty selection.
    """
    known = parts()
    if names is None:
        return known
    items = [n.strip() for n in (names.split(",") if isinstance(names, str) else names) if n.strip()]
    if items == ["all"]:
        return known
    if not items:
        raise ResultsError(f"no parts given; known: {', '.join(p.name for p in known)}")
    unknown = [n for n in items if n not in {p.name for p in known}]
    if unknown:
        raise ResultsError(
            f"unknown part{'s' if len(unknown) > 1 else ''} {', '.join(unknown)}; "
            f"known: {', '.join(p.name for p in known)}"
        )
    return [p for p in known if p.name in items]


def register_snippet(snippet: Snippet) -> Snippet:
    """Add a composed README snippet (replacing one of the same name).

    Parameters
    ----------
    snippet : Snippet
        The snippet and the parts it is built from.

    Returns
    -------
    Snippet
        ``snippet``.
    """
    _SNIPPETS[snippet.name] = snippet
    return snippet


def snippets() -> list[Snippet]:
    """The registered composed snippets.

    Returns
    -------
    list of Snippet
        In registration order.
    """
    _load()
    return list(_SNIPPETS.values())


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
