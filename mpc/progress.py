"""The one progress bar: a ``tqdm`` bar that is a silent no-op when disabled.

``enabled``: ``True`` shows the bar, ``False`` hides it, ``None`` shows it only when
stderr is a terminal (tqdm's own rule).  A disabled bar still accepts ``update``,
``set_postfix`` and ``close``, so callers never test for it.
"""

from __future__ import annotations

from tqdm import tqdm


def progress_bar(total: int, desc: str, *, unit: str, enabled: bool | None = False, leave: bool = True) -> tqdm:
    """A bar of ``total`` ``unit``s labelled ``desc`` (``leave=False``: erased when closed)."""
    return tqdm(total=total, desc=desc, unit=unit, leave=leave, disable=None if enabled is None else not enabled)
