"""The social-force model's interaction forces in one compiled loop (numba, compiled on the first crowd's first step
and cached on disk; plain Python where numba cannot compile).

:func:`forces` is :func:`mpc.agents.world.social_repulsion` and :func:`mpc.agents.world.disc_repulsion`, each
weighted by :func:`mpc.agents.world.fov_weight` and summed over the others: the same formulas (those functions are
their reference, tests/test_agents.py), without the dozens of small numpy arrays a substep of them makes.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

_compiled: Any = None


def _forces(p, e, P, V, reach, centers, radii, prm, acc):
    """Into ``acc`` ``(m, 2)``: every walker's weighted sum of the others' and the discs' repulsion.  ``prm``:
    ``(V0, sigma, step, U0, R, cos(fov / 2), c)``; the first ``m`` rows of ``P`` are the walkers themselves."""
    V0, sigma, step, U0, R, cos_half, c = prm[0], prm[1], prm[2], prm[3], prm[4], prm[5], prm[6]
    m, K, D = p.shape[0], P.shape[0], centers.shape[0]
    for a in range(m):
        ax, ay = 0.0, 0.0
        ex, ey = e[a, 0], e[a, 1]
        for b in range(K):
            if b == a:
                continue
            rx, ry = p[a, 0] - P[b, 0], p[a, 1] - P[b, 1]
            speed = math.sqrt(V[b, 0] ** 2 + V[b, 1] ** 2)
            ebx, eby = (V[b, 0] / speed, V[b, 1] / speed) if speed > 1e-9 else (V[b, 0], V[b, 1])
            s = speed * step
            r2x, r2y = rx - s * ebx, ry - s * eby
            nr = max(math.sqrt(rx * rx + ry * ry), 1e-6)
            nr2 = max(math.sqrt(r2x * r2x + r2y * r2y), 1e-6)
            sum_n = nr + nr2
            bb = max(0.5 * math.sqrt(max(sum_n * sum_n - s * s, 1e-12)), 1e-3)
            mag = (V0 / sigma) * math.exp(-(bb - reach[b]) / sigma) * sum_n / (4.0 * bb)
            fx, fy = mag * (rx / nr + r2x / nr2), mag * (ry / nr + r2y / nr2)
            w = 1.0 if -(ex * fx + ey * fy) >= math.sqrt(fx * fx + fy * fy) * cos_half else c
            ax += w * fx
            ay += w * fy
        for i in range(D):
            rx, ry = p[a, 0] - centers[i, 0], p[a, 1] - centers[i, 1]
            n = max(math.sqrt(rx * rx + ry * ry), 1e-6)
            mag = (U0 / R) * math.exp(-max(n - radii[i], 0.0) / R)
            fx, fy = mag * rx / n, mag * ry / n
            w = 1.0 if -(ex * fx + ey * fy) >= math.sqrt(fx * fx + fy * fy) * cos_half else c
            ax += w * fx
            ay += w * fy
        acc[a, 0] += ax
        acc[a, 1] += ay


def forces(
    p: np.ndarray, e: np.ndarray, P: np.ndarray, V: np.ndarray, reach: np.ndarray, centers: np.ndarray,
    radii: np.ndarray, prm: np.ndarray, acc: np.ndarray,
) -> None:  # fmt: skip
    """Add the interaction forces to ``acc`` (module docstring), compiled where numba can."""
    global _compiled
    if _compiled is None:
        try:
            import numba

            try:
                _compiled = numba.njit(cache=True)(_forces)
            except RuntimeError:  # no writable cache
                _compiled = numba.njit(cache=False)(_forces)
        except ImportError:  # pragma: no cover - numba is a dependency; plain Python where it is missing
            _compiled = _forces
    _compiled(p, e, P, V, reach, centers, radii, prm, acc)
