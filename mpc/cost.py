"""The tracking cost, written once for IPOPT (CasADi), the QP (Gauss-Newton) and DP (numpy).

Stage and terminal cost of an error ``e = (p~, e_theta)`` and control ``u``:

    l(e, u) = p~' Q p~ + q (1 - cos e_theta)^2 + u' R u
    l_T(e)  = p~' Q p~ + q (1 - cos e_theta)

and a horizon ``T`` plan costs ``sum_t gamma^t l(e_t, u_t) + gamma^T l_T(e_T)``.

Both are sums of squares, which the QP's Gauss-Newton model uses.  With
``Q = L_Q L_Q'`` and ``R = L_R L_R'`` (Cholesky),

    l(e, u) = || (L_Q' p~,  sqrt(q) (1 - cos e_theta),  L_R' u) ||^2
    l_T(e)  = || (L_Q' p~,  sqrt(2 q) sin(e_theta / 2)) ||^2       (1 - cos = 2 sin^2(./2))
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from functools import cached_property
from typing import Any

import numpy as np

from .scenario import CostWeights
from .symbolic import components, math_for


def _quad(M, a, b):
    """``(a, b) M (a, b)'`` for a symmetric 2x2 ``M``, elementwise over batches (a zero cross term skipped: the
    same value for finite ``a, b``, three array operations fewer on the hot paths)."""
    if M[0][1] == 0:
        return M[0][0] * a * a + M[1][1] * b * b
    return M[0][0] * a * a + 2.0 * M[0][1] * a * b + M[1][1] * b * b


@dataclass(frozen=True)
class TrackingCost:
    Q: tuple
    q: float
    R: tuple
    gamma: float = 1.0

    @classmethod
    def from_weights(cls, w: CostWeights) -> TrackingCost:
        return cls(Q=w.Q, q=w.q, R=w.R, gamma=w.gamma)

    # ------------------------------------------------------------------ values
    def stage(self, e, u):
        """``l(e, u)``; numpy batches (last axis components) or CasADi columns."""
        if type(e) is np.ndarray and type(u) is np.ndarray:  # no dispatch on the hot paths, the same arithmetic
            ex, ey, eth, v, w = e[..., 0], e[..., 1], e[..., 2], u[..., 0], u[..., 1]
            return _quad(self.Q, ex, ey) + self.q * (1.0 - np.cos(eth)) ** 2 + _quad(self.R, v, w)
        m = math_for(e, u)
        ex, ey, eth = components(e, 3)
        v, w = components(u, 2)
        return _quad(self.Q, ex, ey) + self.q * (1.0 - m.cos(eth)) ** 2 + _quad(self.R, v, w)

    def terminal(self, e):
        """``l_T(e)``."""
        if type(e) is np.ndarray:
            return _quad(self.Q, e[..., 0], e[..., 1]) + self.q * (1.0 - np.cos(e[..., 2]))
        m = math_for(e)
        ex, ey, eth = components(e, 3)
        return _quad(self.Q, ex, ey) + self.q * (1.0 - m.cos(eth))

    def plan_cost(self, E: np.ndarray, U: np.ndarray, terminal: Callable[[np.ndarray], Any] | None = None) -> Any:
        """Discounted cost of a plan: errors ``E`` ``(T+1, 3)``, controls ``U`` ``(T, 2)`` (numpy); of a
        batch of plans ``(n, T+1, 3)``, ``(n, T, 2)``, the ``(n,)`` costs.  A float for one plan.
        ``terminal``: another terminal cost of ``e_T`` in place of ``l_T``, with its weight ``gamma^T``
        (a controller's GPI value, ``terminal=gpi``)."""
        T = U.shape[-2]
        disc = self.gamma ** np.arange(T + 1)
        l_T = self.terminal(E[..., T, :])
        value = self.stage(E[..., :T, :], U) @ disc[:T] + disc[T] * l_T
        if terminal is not None:  # as a correction of l_T's term: the arithmetic the recorded runs were made with
            value = value + disc[T] * (terminal(E[..., T, :]) - l_T)
        return float(value) if np.ndim(value) == 0 else value

    # ------------------------------------------------------------------ least-squares form
    @cached_property
    def _LQt(self) -> np.ndarray:
        return np.linalg.cholesky(np.array(self.Q)).T

    @cached_property
    def _LRt(self) -> np.ndarray:
        return np.linalg.cholesky(np.array(self.R)).T

    def stage_residual(self, e: np.ndarray, u: np.ndarray) -> np.ndarray:
        """Residual ``rho`` with ``l = ||rho||^2``, shape ``(..., 5)``."""
        e, u = np.asarray(e, float), np.asarray(u, float)
        return np.concatenate(
            [e[..., :2] @ self._LQt.T, (np.sqrt(self.q) * (1.0 - np.cos(e[..., 2])))[..., None], u @ self._LRt.T],
            axis=-1,
        )

    def stage_residual_jacobian(self, e: np.ndarray) -> np.ndarray:
        """``d rho / d(e, u)``, shape ``(..., 5, 5)``; only the heading row depends on ``e``."""
        e = np.asarray(e, float)
        J = np.zeros(e.shape[:-1] + (5, 5))
        J[..., 0:2, 0:2] = self._LQt
        J[..., 2, 2] = np.sqrt(self.q) * np.sin(e[..., 2])
        J[..., 3:5, 3:5] = self._LRt
        return J

    def terminal_residual(self, e: np.ndarray) -> np.ndarray:
        """Residual with ``l_T = ||rho_T||^2``, shape ``(..., 3)``."""
        e = np.asarray(e, float)
        return np.concatenate(
            [e[..., :2] @ self._LQt.T, (np.sqrt(2.0 * self.q) * np.sin(e[..., 2] / 2.0))[..., None]], axis=-1
        )

    def terminal_residual_jacobian(self, e: np.ndarray) -> np.ndarray:
        """``d rho_T / d e``, shape ``(..., 3, 3)``."""
        e = np.asarray(e, float)
        J = np.zeros(e.shape[:-1] + (3, 3))
        J[..., 0:2, 0:2] = self._LQt
        J[..., 2, 2] = np.sqrt(2.0 * self.q) * 0.5 * np.cos(e[..., 2] / 2.0)
        return J
