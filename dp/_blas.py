"""Keep OpenBLAS single-threaded while the DP runs its many small matrix products.

The backup of one stage is a few hundred ``25 x 25``-sized products.  OpenBLAS's threads do
not pay at that size, and on a loaded 2-core machine they cost up to 10x (each product waits
for a busy core at its barrier).  :func:`single_threaded_blas` sets the thread count of every
OpenBLAS loaded in this process to 1 for the duration of a ``with`` block and restores it
afterwards.  It is best effort: where the library or its entry points are not found (another
BLAS, another OS) it does nothing.
"""
from __future__ import annotations

import contextlib
import ctypes
from functools import lru_cache

_NAMES = (("scipy_openblas_get_num_threads64_", "scipy_openblas_set_num_threads64_"),
          ("scipy_openblas_get_num_threads", "scipy_openblas_set_num_threads"),
          ("openblas_get_num_threads64_", "openblas_set_num_threads64_"),
          ("openblas_get_num_threads", "openblas_set_num_threads"))


@lru_cache(maxsize=1)
def _controls() -> tuple:
    try:
        import numpy  # noqa: F401  (make sure numpy's BLAS is loaded)
        with open("/proc/self/maps") as fh:
            paths = sorted({line.split()[-1] for line in fh if "openblas" in line.lower() and "/" in line})
    except OSError:
        return ()
    found = []
    for path in paths:
        try:
            lib = ctypes.CDLL(path)
        except OSError:
            continue
        for get, set_ in _NAMES:
            if hasattr(lib, get) and hasattr(lib, set_):
                g, s = getattr(lib, get), getattr(lib, set_)
                g.restype = ctypes.c_int
                s.argtypes = [ctypes.c_int]
                found.append((g, s))
                break
    return tuple(found)


@contextlib.contextmanager
def single_threaded_blas():
    saved = []
    for get, set_ in _controls():
        try:
            saved.append((set_, int(get())))
            set_(1)
        except Exception:  # pragma: no cover - best effort
            pass
    try:
        yield
    finally:
        for set_, n in saved:
            set_(n)
