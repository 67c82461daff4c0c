"""Angles, free space and the convex pieces of it.

The free space is a box (the workspace) minus a set of discs.  Its signed
distance is the minimum of the distances to each box face and to each disc
boundary, positive in free space:

    d(p) = min( p_x - x_min, x_max - p_x, p_y - y_min, y_max - p_y,
                min_i ||p - c_i|| - r_i )

:func:`tangent_halfspaces` gives the convex inner approximation the QP uses:
the half-space tangent to each (inflated) disc at the projection of a nominal
point onto its circle.  Because a disc lies entirely on one side of any of its
tangent lines, every point of the half-space is outside the disc.
:func:`stage_halfspaces` does the same for discs that move (a centre per point),
and :func:`nearest_slots` picks the discs a fixed number of rows per point keeps.
"""

from __future__ import annotations

import numpy as np

TWO_PI = 2.0 * np.pi


def wrap_angle(a):
    """Wrap angles to ``[-pi, pi)`` (numpy arrays or scalars).

    This is the only angle wrap in the toolkit; every module calls it.
    """
    return np.mod(np.asarray(a, dtype=float) + np.pi, TWO_PI) - np.pi


def box_distance(points: np.ndarray, workspace) -> np.ndarray:
    """Signed distance to the workspace boundary (positive inside), shape ``points.shape[:-1]``."""
    p = np.asarray(points, dtype=float)
    xmin, xmax, ymin, ymax = workspace
    faces = np.stack([p[..., 0] - xmin, xmax - p[..., 0], p[..., 1] - ymin, ymax - p[..., 1]], axis=-1)
    return faces.min(axis=-1)


def disc_distances(points: np.ndarray, centers: np.ndarray, radii: np.ndarray) -> np.ndarray:
    """Signed distance from each point to each disc boundary, shape ``(..., n_discs)``."""
    p = np.asarray(points, dtype=float)[..., None, :]
    return np.linalg.norm(p - centers, axis=-1) - radii


def tangent_halfspaces(
    points: np.ndarray, centers: np.ndarray, radii: np.ndarray, fallback_directions: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Half-spaces ``a . p >= b`` tangent to each disc at the nominal points' projections.

    ``points`` has shape ``(N, 2)``; returns ``a`` of shape ``(N, n_discs, 2)``
    (unit outward normals) and ``b`` of shape ``(N, n_discs)``.  A nominal point
    at (or numerically at) a centre has no projection; there the normal is
    ``fallback_directions`` (``(N, 2)``, e.g. the heading), or +x when absent.
    """
    p = np.asarray(points, dtype=float)
    d = p[:, None, :] - centers[None, :, :]
    norm = np.sqrt((d * d).sum(axis=-1, keepdims=True))
    degenerate = norm < 1e-9
    if not degenerate.any():  # the common case, without building the fallback (this runs per QP step)
        a = d / norm
        return a, (a * centers).sum(axis=-1) + radii[None, :]
    if fallback_directions is None:
        fallback = np.broadcast_to(np.array([1.0, 0.0]), d.shape)
    else:
        fd = np.asarray(fallback_directions, dtype=float)
        fd = fd / np.maximum(np.linalg.norm(fd, axis=-1, keepdims=True), 1e-12)
        fallback = np.broadcast_to(fd[:, None, :], d.shape)
    a = np.where(degenerate, fallback, d / np.where(degenerate, 1.0, norm))
    b = np.einsum("nok,ok->no", a, centers) + radii[None, :]
    return a, b


def stage_halfspaces(
    points: np.ndarray, centers: np.ndarray, radii: np.ndarray, fallback_directions: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Half-spaces ``a . p >= b`` tangent to discs that move: point ``t`` against its own discs.

    Parameters
    ----------
    points : numpy.ndarray
        ``(N, 2)`` the nominal points.
    centers : numpy.ndarray
        ``(N, K, 2)`` the discs' centres at each point's time.
    radii : numpy.ndarray
        ``(N, K)`` their radii.
    fallback_directions : numpy.ndarray
        ``(N, 2)`` unit normals where a point sits at (numerically at) a centre.

    Returns
    -------
    a : numpy.ndarray
        ``(N, K, 2)`` unit outward normals ``(p_t - c_tj) / ||p_t - c_tj||``.
    b : numpy.ndarray
        ``(N, K)`` ``a . c + R``: every point of the half-space is outside the disc.
    """
    d = np.asarray(points, dtype=float)[:, None, :] - centers
    norm = np.sqrt((d * d).sum(axis=-1, keepdims=True))
    degenerate = norm < 1e-9
    a = d / np.where(degenerate, 1.0, norm)
    if degenerate.any():
        a = np.where(degenerate, np.broadcast_to(fallback_directions[:, None, :], d.shape), a)
    return a, (a * centers).sum(axis=-1) + radii


def nearest_slots(gaps: np.ndarray, k: int) -> np.ndarray:
    """The ``k`` smallest entries of each row of ``gaps`` ``(N, n)`` (``k < n``), as column indices ``(N, k)``
    in increasing order (so a row's slots are in a canonical order, whoever picks them)."""
    return np.sort(np.argpartition(gaps, k - 1, axis=1)[:, :k], axis=1)


def discs_between(path_a: np.ndarray, path_b: np.ndarray, centers: np.ndarray) -> np.ndarray:
    """Which disc centres lie between two paths from the same start: ``(n_discs,)`` booleans.

    The paths ``(N, 2)`` and ``(M, 2)`` are closed into one polygon (``a`` forward, then ``b`` backward
    from its end, so the segment from ``a``'s end to ``b``'s closes it) and a centre is between them where
    the polygon's winding number about it is not zero: the sum of the signed angles its edges subtend,
    over ``2 pi``.  Two paths pass every disc on the same side (are in the same homotopy class of the
    punctured plane) exactly when no centre is between them.  A centre on the polygon counts as between.
    """
    ring = np.concatenate([np.asarray(path_a, dtype=float), np.asarray(path_b, dtype=float)[::-1]])
    rel = ring[None, :, :] - np.asarray(centers, dtype=float)[:, None, :]  # (n_discs, N + M, 2)
    angle = np.arctan2(rel[..., 1], rel[..., 0])
    turn = wrap_angle(np.diff(angle, axis=1, append=angle[:, :1])).sum(axis=1)
    return np.abs(turn) > np.pi
