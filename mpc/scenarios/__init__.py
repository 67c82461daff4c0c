"""The scenario files that ship with the toolkit, read as package data (``importlib.resources``).

A bundled scenario is named by its path under this package without ``.toml``: ``corner``,
``noise_2x``, ``gpi/s_curve``.  ``mpc-track run --scenario corner`` and ``load_scenario("corner")``
read it wherever the toolkit is installed; a path to a file of that name wins over the bundled one.
``mpc-track scenario --list`` lists them with their descriptions.

The files: held-out examples (a circle, a figure-eight and one with a crossing disc, a waypoint corner, an
open field, a far start, a long horizon, twice and three times the noise, a disc trap on a circle) and, under
``gpi/``, the waypoint paths and far starts the GPI results are measured on.
"""

from __future__ import annotations

import tomllib
from importlib import resources
from importlib.resources.abc import Traversable

SUFFIX = ".toml"


def _root() -> Traversable:
    return resources.files(__name__)


def _walk(folder: Traversable, prefix: str = "") -> list[str]:
    out: list[str] = []
    for item in sorted(folder.iterdir(), key=lambda t: t.name):
        if item.is_dir() and not item.name.startswith(("_", ".")):
            out += _walk(item, f"{prefix}{item.name}/")
        elif item.name.endswith(SUFFIX):
            out.append(prefix + item.name[: -len(SUFFIX)])
    return out


def names() -> list[str]:
    """Every bundled scenario's name (``corner``, ``gpi/s_curve``, ...), sorted.

    Returns
    -------
    list of str
        The names.
    """
    return _walk(_root())


def find(name: str) -> Traversable | None:
    """The bundled file ``name`` names (with or without ``.toml``), or None.

    Parameters
    ----------
    name : str
        A bundled name such as ``corner`` or ``gpi/s_curve.toml``.

    Returns
    -------
    Traversable or None
        The resource (read it with ``read_text()``).
    """
    stem = name[: -len(SUFFIX)] if name.endswith(SUFFIX) else name
    if stem not in names():
        return None
    item = _root()
    for part in (stem + SUFFIX).split("/"):
        item = item.joinpath(part)
    return item


def read(name: str) -> str:
    """The text of the bundled scenario ``name``.

    Parameters
    ----------
    name : str
        A bundled name.

    Returns
    -------
    str
        The TOML text.

    Raises
    ------
    KeyError
        When no bundled scenario has that name.
    """
    item = find(name)
    if item is None:
        raise KeyError(name)
    return item.read_text(encoding="utf-8")


def description(name: str) -> str:
    """The first sentence of the bundled scenario ``name``'s leading comment (or its ``name`` key), for listings.

    Parameters
    ----------
    name : str
        A bundled name.

    Returns
    -------
    str
        One line.
    """
    text = read(name)
    comment = []
    for line in text.splitlines():
        if not line.startswith("#"):
            break
        comment.append(line.lstrip("#").strip())
    words = " ".join(comment)
    if not words:
        return str(tomllib.loads(text).get("name", ""))
    return words.split(". ")[0].rstrip(".") + "."
