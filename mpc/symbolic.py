"""Tiny shim so one formula serves numpy arrays and CasADi symbols.

numpy values use the last axis for components (any batch shape in front);
CasADi values are column vectors, indexed by row.
"""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np

try:  # casadi is a runtime dependency, but the numpy path must not need it
    import casadi as ca

    _CASADI_TYPES: tuple[type, ...] = (ca.SX, ca.MX, ca.DM)
except ImportError:  # pragma: no cover
    ca = None  # type: ignore[assignment]
    _CASADI_TYPES = ()

_NUMPY_MATH = SimpleNamespace(cos=np.cos, sin=np.sin, sqrt=np.sqrt)


def is_symbolic(*values) -> bool:
    return any(isinstance(v, _CASADI_TYPES) for v in values)


def math_for(*values):
    """``cos``/``sin``/``sqrt`` of the right library for these values."""
    if is_symbolic(*values):
        return SimpleNamespace(cos=ca.cos, sin=ca.sin, sqrt=ca.sqrt)
    return _NUMPY_MATH


def components(x, n: int):
    """The ``n`` components of ``x``: rows of a CasADi column, last-axis slices of a numpy array."""
    if is_symbolic(x):
        return [x[i] for i in range(n)]
    x = np.asarray(x, dtype=float)
    return [x[..., i] for i in range(n)]


def stack(parts, like):
    """Inverse of :func:`components`."""
    if is_symbolic(like, *parts):
        return ca.vertcat(*parts)
    # np.stack(np.broadcast_arrays(*parts), axis=-1), without its overhead (this runs per QP step)
    shapes = [np.shape(q) for q in parts]
    shape = shapes[0] if all(s == shapes[0] for s in shapes) else np.broadcast_shapes(*shapes)
    out = np.empty(shape + (len(parts),), dtype=np.result_type(*parts))
    for i, q in enumerate(parts):
        out[..., i] = q
    return out
