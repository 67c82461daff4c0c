"""Discrete unicycle kinematics and the tracking-error dynamics derived from them.

    x[k+1] = x[k] + dt (cos(theta) v, sin(theta) v, w) + w[k]

The error ``e = x - r`` (angle wrapped) evolves, with the noise at its mean, as

    e[k+1] = f(e[k] + r[k], u[k]) - r[k+1]

which is the error dynamics of docs/problem.md written through the same ``f``.  Both
functions accept numpy arrays (last axis = components, any leading batch
shape) and CasADi symbols (column vectors), so IPOPT, the QP linearisation,
GPI and the simulator all use this single definition.  Angles are *not*
wrapped here: inside an optimiser a wrap is a discontinuity, and the cost only
sees the heading through ``cos``.  Callers that need ``[-pi, pi)`` apply
:func:`mpc.geometry.wrap_angle`.
"""

from __future__ import annotations

import numpy as np

from .symbolic import components, math_for, stack


def unicycle_step(x, u, dt: float):
    """``x + dt (cos(theta) v, sin(theta) v, w)``."""
    if type(x) is np.ndarray and type(u) is np.ndarray:  # the hot path (every QP step): no dispatch, same arithmetic
        th, v = x[..., 2], u[..., 0]
        out = np.empty(np.broadcast_shapes(x.shape, u.shape[:-1] + (3,)))
        out[..., 0] = x[..., 0] + dt * np.cos(th) * v
        out[..., 1] = x[..., 1] + dt * np.sin(th) * v
        out[..., 2] = th + dt * u[..., 1]
        return out
    m = math_for(x, u)
    px, py, th = components(x, 3)
    v, w = components(u, 2)
    return stack([px + dt * m.cos(th) * v, py + dt * m.sin(th) * v, th + dt * w], like=x)


def error_step(e, u, ref_now, ref_next, dt: float):
    """Mean next error ``f(e + r_k, u) - r_{k+1}`` (reference rows ``(rx, ry, alpha)``)."""
    return unicycle_step(e + ref_now, u, dt) - ref_next


_EYE3 = np.eye(3)


def unicycle_jacobians(x: np.ndarray, u: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """``A = df/dx`` (``(..., 3, 3)``) and ``B = df/du`` (``(..., 3, 2)``) for numpy batches.

    The error dynamics have the same Jacobians, evaluated at ``x = e + r_k``.
    """
    x = np.asarray(x, dtype=float)
    u = np.asarray(u, dtype=float)
    th, v = x[..., 2], u[..., 0]
    c, s = np.cos(th), np.sin(th)
    batch = th.shape
    A = np.empty(batch + (3, 3))
    A[...] = _EYE3
    A[..., 0, 2] = -dt * s * v
    A[..., 1, 2] = dt * c * v
    B = np.zeros(batch + (3, 2))
    B[..., 0, 0] = dt * c
    B[..., 1, 0] = dt * s
    B[..., 2, 1] = dt
    return A, B


def unicycle_rollout(x0: np.ndarray, U: np.ndarray, dt: float) -> np.ndarray:
    """States ``(..., T+1, 3)`` of :func:`unicycle_step` applied to controls ``U`` ``(..., T, 2)`` from
    ``x0`` ``(..., 3)`` (numpy): the same recursion in closed form, ``theta`` first (cumulative sums)."""
    x0, U = np.asarray(x0, dtype=float), np.asarray(U, dtype=float)
    X = np.empty(U.shape[:-1][:-1] + (U.shape[-2] + 1, 3))
    X[..., 0, :] = x0
    X[..., 1:, 2] = x0[..., 2:3] + dt * np.cumsum(U[..., 1], axis=-1)
    th, v = X[..., :-1, 2], U[..., 0]
    X[..., 1:, 0] = x0[..., 0:1] + dt * np.cumsum(np.cos(th) * v, axis=-1)
    X[..., 1:, 1] = x0[..., 1:2] + dt * np.cumsum(np.sin(th) * v, axis=-1)
    return X
