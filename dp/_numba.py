"""numba, where it is installed: ``jit`` compiles a kernel (cached on disk where numba can write a cache).

numba compiles a kernel on its first call (seconds) and caches it on disk (loading takes a fraction of a
second): in ``$NUMBA_CACHE_DIR`` if set, else in ``__pycache__`` beside the module if that is writable,
else in numba's user cache directory (``~/.cache/numba``); where none is writable it compiles in every
process.  Without numba the kernels run as plain Python (slowly), which the tests use to check their logic.
"""

from __future__ import annotations

import importlib
from typing import Any

try:  # optional at import: imported by name, so that type checks pass with and without it installed
    numba: Any = importlib.import_module("numba")
except ImportError:  # pragma: no cover - exercised where numba is not installed
    numba = None
HAVE_NUMBA = numba is not None


def jit(fn):
    """``numba.njit`` with the on-disk cache where numba can write one (else compiled per process), the
    plain function without numba.  ``nogil``: the DP's kernels run on several threads at once."""
    if numba is None:  # pragma: no cover
        return fn
    try:
        return numba.njit(cache=True, nogil=True)(fn)
    except RuntimeError:  # "no locator available": neither __pycache__ nor numba's user cache is writable
        return numba.njit(cache=False, nogil=True)(fn)
