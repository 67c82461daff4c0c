"""The results page's parts, one module each, in page order, and their registry.

A part module defines ``PART`` (a :class:`lab.results.core.Part`: ``compute(ctx) -> data`` runs its studies,
``render(data, ctx) -> PartOutput`` writes its section from those numbers alone) and may define
``SNIPPETS`` (composed :class:`~lab.results.core.Snippet` objects built from several parts' numbers).
Adding a part is one module here and one line in :data:`ORDER`; :func:`parts` lists them in that order.
"""

from __future__ import annotations

import importlib
from collections.abc import Sequence

from ..results.core import Part, ResultsError, Snippet

#: the part modules of this package, in page order
ORDER = (
    "compare",
    "oracle",
    "horizon",
    "tails",
    "deadline",
    "gpi",
    "warehouse",
    "gpi_scenarios",
    "reliability",
    "margins",
    "suite",
    "traps",
    "refiner",
    "shield",
    "chance",
    "course",
    "gym",
    "crowd",
)

_PARTS: list[Part] = []
_SNIPPETS: dict[str, Snippet] = {}


def register_part(part: Part) -> Part:
    """Add ``part`` at the end of the page (one registered under the same name is replaced in its place).

    Parameters
    ----------
    part : Part
        The part.

    Returns
    -------
    Part
        ``part``.
    """
    names = [p.name for p in _PARTS]
    if part.name in names:
        _PARTS[names.index(part.name)] = part
    else:
        _PARTS.append(part)
    return part


def parts() -> list[Part]:
    """The registered parts, in page order (:data:`ORDER`).

    Returns
    -------
    list of Part
        A new list.
    """
    return list(_PARTS)


def part_named(name: str) -> Part | None:
    """The registered part ``name``, or None.

    Parameters
    ----------
    name : str
        A part's name.

    Returns
    -------
    Part or None
        The part.
    """
    return next((p for p in parts() if p.name == name), None)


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
    """Add a composed snippet (replacing one of the same name).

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
    return list(_SNIPPETS.values())


for _name in ORDER:
    _module = importlib.import_module(f"{__name__}.{_name}")
    register_part(_module.PART)
    for _snippet in getattr(_module, "SNIPPETS", ()):
        register_snippet(_snippet)
