r"""The GPI value ``V(t, e)`` as the MPCs' terminal cost: a smooth interpolant and its quadratic model.

Interpolant
-----------
A solved policy holds ``V`` on the nodes of a tensor grid (:mod:`dp.grid`: heading periodic,
position axes non-uniform on ``[-L, L]``) for every stage ``t``.  The DP itself reads ``V``
between nodes multilinearly, which is only C0: its gradient jumps at every cell face, and
an interior-point method on it does not converge.  Here ``V_t`` is a tensor-product cubic
*Hermite* interpolant: on each axis, between nodes ``x_i`` and ``x_{i+1}`` (``h = x_{i+1} - x_i``,
``s = (x - x_i) / h``),

    f(x) = h00(s) f_i + h h10(s) d_i + h01(s) f_{i+1} + h h11(s) d_{i+1}

with the cubic Hermite basis ``h00 = 2s^3 - 3s^2 + 1``, ``h10 = s^3 - 2s^2 + s``,
``h01 = -2s^3 + 3s^2``, ``h11 = s^3 - s^2``; in three dimensions each node carries ``V`` and
its seven mixed first derivatives ``V_a, V_ab, V_abc`` (``a, b, c`` distinct axes), and a
point uses the ``2 x 2 x 2`` nodes of its cell (64 numbers).  It equals ``V`` at every node,
and since neighbouring cells share the nodal data it is C1 everywhere (its Hessian jumps
at the faces: C1, not C2).  The nodal slopes are local (built in well under a second):

    d_i = (h_{i-1} delta_i + h_i delta_{i-1}) / (h_{i-1} + h_i),  clipped to |d_i| <= 3 min(|delta_{i-1}|, |delta_i|)

(``delta``: the cell's slope), the three-point derivative (exact on quadratics) under the
Fritsch-Carlson bound, which keeps each cell monotone where the data is, so the steps of
the collision penalty do not ring into spurious dips.  Mixed derivatives apply the same
rule along the second (third) axis to the first one's slopes.

Beyond the grid
---------------
Each position axis gets one extra node per side at distance ``D`` (far beyond any
workspace) with value ``f_e + g D + a D^2`` and slope ``g + 2 a D``, where ``f_e`` is the
edge value, ``g`` the outward slope of the last cell (never pointing inward) and ``a``
the terminal weight ``Q``'s diagonal entry; the edge node's slope is ``g``.  A cubic
Hermite cell reproduces a quadratic exactly, so off the grid ``V`` grows as
``f_e + g d + a d^2`` with the distance ``d`` from the edge, C1 across it.  Beyond ``D`` the
point is clamped (flat), a case no error inside the workspace reaches.  The heading is
wrapped onto the periodic axis.

Quadratic model (QP backends)
-----------------------------
``V(e) ~ V^ + g'(e - e^) + 1/2 (e - e^)' H+ (e - e^)`` at the nominal terminal error
``e^``, with ``H+`` the Hessian with its negative eigenvalues set to zero (the closest
PSD matrix in the Frobenius norm), so the QP stays convex.

Discounting
-----------
``V`` is the DP's discounted cost-to-go (its own ``gamma``, 0.95 by default) from the
terminal stage on.  It replaces ``l_T`` with the same weight ``gamma_mpc^T`` the MPC gives
``l_T``: the plan costs ``sum_{t<T} gamma_mpc^t l + gamma_mpc^T V(k+T, e_T)``.  With the
default ``gamma_mpc = 1`` the horizon is undiscounted and the DP's discount applies from
``T`` on.

On a finite horizon (a non-periodic reference, or a run shorter than the period: the DP's
``V_k``, ``k = 0..N``, :mod:`dp.model`) ``V_{k+T}`` is the same: the discounted cost-to-go from
``k + T`` to the run's end ``N``, where it is ``V_N = l_T + C_coll [not clear]``.

Stages
------
The terminal error of the plan made at step ``k`` is at step ``k + T``, so the stage is
``(k + T) mod P`` for a periodic reference (``P``: the period), and ``min(k + T, N)`` on a
finite horizon of ``N`` steps: a terminal step beyond the run's end uses stage ``N``, the
terminal cost.  :meth:`TerminalValue.stage` is the one place that maps a step to a row of
the table.
"""

from __future__ import annotations

import bisect
import math
import os
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from ..geometry import wrap_angle
from ..options import Options, option
from ..plugins import check_provider, provider
from ..scenario import Scenario

TERMINALS = ("quadratic", "gpi")


@dataclass(frozen=True)
class PolicySourceOptions(Options):
    """Where an MPC's GPI services (``terminal=gpi``, ``guide=gpi``) take the scenario's policy from."""

    GROUP: ClassVar[str] = "GPI policy"
    ALIASES: ClassVar[dict[str, str]] = {"terminal_policy": "policy"}

    policy: Any = option(
        None,
        "the GPI policy file the GPI services use (a ready TerminalValue also serves terminal=gpi); "
        "None: the cached solve of --solver gpi",
    )


@dataclass(frozen=True)
class TerminalOptions(PolicySourceOptions):
    """The terminal cost's option, a group of every MPC's options."""

    GROUP: ClassVar[str] = "terminal value"

    terminal: str = option(
        "quadratic",
        "terminal cost: 'quadratic' (l_T), or a terminal provider: 'gpi' (the scenario's GPI value; the QP takes "
        "its convex quadratic model)",
    )

    def validate(self) -> None:
        super().validate()
        check_provider("terminal", self.terminal, "terminal", none="quadratic")


# ----------------------------------------------------------------------------- 1-D pieces
def _slopes(values: np.ndarray, nodes: np.ndarray, axis: int, periodic: bool) -> np.ndarray:
    """Limited three-point slopes along ``axis`` (see the module docstring); one-sided at open ends."""
    A = np.moveaxis(values, axis, -1)
    if periodic:
        h = np.diff(np.append(nodes, nodes[0] + 2 * math.pi))  # n cells, the last closes
        delta = (np.roll(A, -1, axis=-1) - A) / h  # cell i: node i -> i+1
        dm, dp, hm, hp = np.roll(delta, 1, axis=-1), delta, np.roll(h, 1), h
    else:
        h = np.diff(nodes)
        delta = np.diff(A, axis=-1) / h
        dm = np.concatenate([delta[..., :1], delta], axis=-1)
        dp = np.concatenate([delta, delta[..., -1:]], axis=-1)
        hm, hp = np.r_[h[:1], h], np.r_[h, h[-1:]]
    d = (hm * dp + hp * dm) / (hm + hp)
    bound = 3.0 * np.minimum(np.abs(dm), np.abs(dp))
    d = np.clip(d, -bound, bound)
    return np.moveaxis(d, -1, axis)


def _pad(
    values: np.ndarray, nodes: np.ndarray, axis: int, distance: float, curvature: float, outward_only: bool
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One node more per side at ``distance`` beyond the ends of an open axis: ``(nodes, values, slopes)``.

    The end nodes' slopes become the last cells' outward slopes ``g`` (``outward_only``: never
    pointing back into the grid); the new nodes carry the quadratic ``f_e + g D + a D^2`` and
    its slope, which a cubic Hermite cell reproduces exactly.
    """
    A = np.moveaxis(values, axis, -1)
    d = np.moveaxis(_slopes(values, nodes, axis, periodic=False), axis, -1)
    g_lo = (A[..., 1] - A[..., 0]) / (nodes[1] - nodes[0])
    g_hi = (A[..., -1] - A[..., -2]) / (nodes[-1] - nodes[-2])
    if outward_only:
        g_lo, g_hi = np.minimum(g_lo, 0.0), np.maximum(g_hi, 0.0)
    D, a = float(distance), float(curvature)
    A_out = np.concatenate(
        [(A[..., 0] - g_lo * D + a * D * D)[..., None], A, (A[..., -1] + g_hi * D + a * D * D)[..., None]], axis=-1
    )
    d = d.copy()
    d[..., 0], d[..., -1] = g_lo, g_hi
    d_out = np.concatenate([(g_lo - 2 * a * D)[..., None], d, (g_hi + 2 * a * D)[..., None]], axis=-1)
    x = np.r_[nodes[0] - D, nodes, nodes[-1] + D]
    return x, np.moveaxis(A_out, -1, axis), np.moveaxis(d_out, -1, axis)


def _hermite_basis(s: np.ndarray, h: np.ndarray, order: int) -> np.ndarray:
    """Weights ``(N, 4)`` on ``(f_i, d_i, f_{i+1}, d_{i+1})`` of the ``order``-th x-derivative."""
    s2, s3 = s * s, s * s * s
    if order == 0:
        B = [2 * s3 - 3 * s2 + 1, h * (s3 - 2 * s2 + s), -2 * s3 + 3 * s2, h * (s3 - s2)]
        return np.stack(B, axis=-1)
    if order == 1:
        B = [(6 * s2 - 6 * s) / h, 3 * s2 - 4 * s + 1, (-6 * s2 + 6 * s) / h, 3 * s2 - 2 * s]
        return np.stack(B, axis=-1)
    B = [(12 * s - 6) / h**2, (6 * s - 4) / h, (-12 * s + 6) / h**2, (6 * s - 2) / h]
    return np.stack(B, axis=-1)


def _locate(nodes_ext: np.ndarray, x: np.ndarray, n_cells: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Cell index, local coordinate ``s`` in ``[0, 1]`` and cell width for points already on the axis."""
    i = np.clip(np.searchsorted(nodes_ext, x, side="right") - 1, 0, n_cells - 1)
    h = nodes_ext[i + 1] - nodes_ext[i]
    return i, np.clip((x - nodes_ext[i]) / h, 0.0, 1.0), h


# ----------------------------------------------------------------------------- the interpolant
class HermiteValue:
    """C1 tensor cubic Hermite interpolant of stage values ``(S, n_theta, n_x, n_y)`` on a grid.

    Points are errors ``(e_x, e_y, e_theta)`` (last axis), as everywhere in the MPCs.
    """

    def __init__(self, values: np.ndarray, grid, *, curvature: tuple[float, float] = (10.0, 10.0), far: float = 20.0):
        V = np.asarray(values, dtype=float)
        if V.ndim != 4 or V.shape[1:] != grid.stage_shape:
            raise ValueError(f"values {V.shape} do not match the grid's stages {grid.stage_shape}")
        self.n_stages = V.shape[0]
        th = grid.theta_axis.nodes
        x, V1, Vx = _pad(V, grid.x_axis.nodes, 2, far, curvature[0], outward_only=True)
        y, V2, Vy = _pad(V1, grid.y_axis.nodes, 3, far, curvature[1], outward_only=True)
        _, Vx2, Vxy = _pad(Vx, grid.y_axis.nodes, 3, far, 0.0, outward_only=False)
        # layout (S, n_theta, 2, n_x, 2, n_y, 2): after each node index, (value, slope along that axis)
        H = np.empty((self.n_stages, len(th), 2, len(x), 2, len(y), 2))
        for fx, fy, A in ((0, 0, V2), (1, 0, Vx2), (0, 1, Vy), (1, 1, Vxy)):
            H[:, :, 0, :, fx, :, fy] = A
            H[:, :, 1, :, fx, :, fy] = _slopes(A, th, 1, periodic=True)
        self.table = H
        self.theta_ext = np.append(th, th[0] + 2 * math.pi)
        self.n_theta = len(th)
        self.x_nodes, self.y_nodes = x, y
        self.grid = grid
        self._theta_list, self._x_list, self._y_list = list(self.theta_ext), list(x), list(y)

    @property
    def nbytes(self) -> int:
        return self.table.nbytes

    def evaluate(self, stage, e, order: int = 0):
        """``V`` at errors ``e`` ``(..., 3)`` of stage(s) ``stage``; ``order`` 1 or 2 adds the gradient
        ``(..., 3)`` and the Hessian ``(..., 3, 3)`` (in ``(e_x, e_y, e_theta)``), returned as a tuple."""
        e = np.asarray(e, dtype=float)
        batch = e.shape[:-1]
        p = e.reshape(-1, 3)
        n = p.shape[0]
        t = np.broadcast_to(np.asarray(stage, dtype=np.intp), batch).reshape(-1)
        th = wrap_angle(p[:, 2])
        th = np.where(th < self.theta_ext[0], th + 2 * math.pi, th)
        it, st, ht = _locate(self.theta_ext, th, self.n_theta)
        xs = np.clip(p[:, 0], self.x_nodes[0], self.x_nodes[-1])
        ys = np.clip(p[:, 1], self.y_nodes[0], self.y_nodes[-1])
        ix, sx, hx = _locate(self.x_nodes, xs, len(self.x_nodes) - 1)
        iy, sy, hy = _locate(self.y_nodes, ys, len(self.y_nodes) - 1)
        two = np.arange(2)
        I_t = np.stack([it, (it + 1) % self.n_theta], axis=1)
        idx = (
            t[:, None, None, None, None, None, None],
            I_t[:, :, None, None, None, None, None],
            two[None, None, :, None, None, None, None],
            (ix[:, None] + two)[:, None, None, :, None, None, None],
            two[None, None, None, None, :, None, None],
            (iy[:, None] + two)[:, None, None, None, None, :, None],
            two[None, None, None, None, None, None, :],
        )
        block = self.table[idx].reshape(n, 4, 4, 4)  # (theta, x, y) each as (f_i, d_i, f_i+1, d_i+1)
        bt = [_hermite_basis(st, ht, k) for k in range(order + 1)]
        bx = [_hermite_basis(sx, hx, k) for k in range(order + 1)]
        by = [_hermite_basis(sy, hy, k) for k in range(order + 1)]

        def c(kx: int, ky: int, kt: int) -> np.ndarray:
            return np.einsum("nabc,na,nb,nc->n", block, bt[kt], bx[kx], by[ky], optimize=False)

        v = c(0, 0, 0).reshape(batch)
        if order == 0:
            return v
        g = np.stack([c(1, 0, 0), c(0, 1, 0), c(0, 0, 1)], axis=-1)
        if order == 1:
            return v, g.reshape(batch + (3,))
        H = np.empty((n, 3, 3))
        H[:, 0, 0], H[:, 1, 1], H[:, 2, 2] = c(2, 0, 0), c(0, 2, 0), c(0, 0, 2)
        H[:, 0, 1] = H[:, 1, 0] = c(1, 1, 0)
        H[:, 0, 2] = H[:, 2, 0] = c(1, 0, 1)
        H[:, 1, 2] = H[:, 2, 1] = c(0, 1, 1)
        return v, g.reshape(batch + (3,)), H.reshape(batch + (3, 3))

    def point(self, stage: int, e) -> tuple[float, np.ndarray, np.ndarray]:
        """``(V, gradient, Hessian)`` at one error: :meth:`evaluate` without its batch overhead
        (the path CasADi's callbacks and the QP take once per evaluation)."""
        ex, ey, eth = float(e[0]), float(e[1]), float(e[2])
        th = (eth - self.theta_ext[0]) % (2 * math.pi) + self.theta_ext[0]
        it, st, ht = _locate_point(self._theta_list, th)
        ix, sx, hx = _locate_point(self._x_list, min(max(ex, self._x_list[0]), self._x_list[-1]))
        iy, sy, hy = _locate_point(self._y_list, min(max(ey, self._y_list[0]), self._y_list[-1]))
        tab = self.table[int(stage)]
        if it + 1 < self.n_theta:
            block = tab[it : it + 2, :, ix : ix + 2, :, iy : iy + 2, :]
        else:  # the cell that closes the circle
            block = tab[[it, 0]][:, :, ix : ix + 2, :, iy : iy + 2, :]
        # contract theta, then y, then x: C[d_theta, d_x, d_y] holds every derivative up to order 2
        A = (_basis_point(st, ht) @ block.reshape(4, 16)).reshape(3, 4, 4) @ _basis_point(sy, hy).T
        C = _basis_point(sx, hx) @ A
        g = np.array([C[0, 1, 0], C[0, 0, 1], C[1, 0, 0]])
        H = np.array(
            [
                [C[0, 2, 0], C[0, 1, 1], C[1, 1, 0]],
                [C[0, 1, 1], C[0, 0, 2], C[1, 0, 1]],
                [C[1, 1, 0], C[1, 0, 1], C[2, 0, 0]],
            ]
        )
        return float(C[0, 0, 0]), g, H


def _locate_point(nodes: list, x: float) -> tuple[int, float, float]:
    i = min(max(bisect.bisect_right(nodes, x) - 1, 0), len(nodes) - 2)
    h = nodes[i + 1] - nodes[i]
    return i, min(max((x - nodes[i]) / h, 0.0), 1.0), h


def _basis_point(s: float, h: float) -> np.ndarray:
    """The three rows (orders 0, 1, 2) of :func:`_hermite_basis` at one point."""
    s2, s3 = s * s, s * s * s
    return np.array(
        [
            [2 * s3 - 3 * s2 + 1, h * (s3 - 2 * s2 + s), -2 * s3 + 3 * s2, h * (s3 - s2)],
            [(6 * s2 - 6 * s) / h, 3 * s2 - 4 * s + 1, (-6 * s2 + 6 * s) / h, 3 * s2 - 2 * s],
            [(12 * s - 6) / (h * h), (6 * s - 4) / h, (-12 * s + 6) / (h * h), (6 * s - 2) / h],
        ]
    )


def psd_part(H: np.ndarray) -> np.ndarray:
    """``H`` with its negative eigenvalues set to zero (the nearest PSD matrix, Frobenius norm)."""
    w, Q = np.linalg.eigh(H)
    return (Q * np.maximum(w, 0.0)[..., None, :]) @ np.swapaxes(Q, -1, -2)


# ----------------------------------------------------------------------------- the terminal cost
@dataclass
class TerminalValue:
    """The terminal cost ``V(stage(k), e_T)`` of an MPC with horizon ``T`` and its interpolant."""

    interpolant: HermiteValue
    horizon: int  # the MPC's T
    period: int  # rows of the table: P (periodic) or N + 1 (finite horizon)
    source: str = ""
    info: dict[str, Any] | None = None
    periodic: bool = True  # False: rows are the finite horizon's V_0..V_N

    def stage(self, k: int) -> int:
        """The table row of the terminal error of the plan made at step ``k``: ``(k + T) mod P``,
        or ``min(k + T, N)`` on a finite horizon."""
        if self.periodic:
            return (int(k) + self.horizon) % self.period
        return min(int(k) + self.horizon, self.period - 1)

    def value(self, stage: int, e) -> float:
        return float(self.interpolant.evaluate(stage, e))

    def at_stage(self, stage: int) -> Callable[[np.ndarray], np.ndarray]:
        """``V(stage, .)`` of errors ``(..., 3)``: the terminal cost of :meth:`mpc.cost.TrackingCost.plan_cost`
        where ``V`` replaces ``l_T`` (the QP's merit, the candidate plans' choice).  One error ``(3,)`` (the
        merit's every line-search trial) takes the interpolant's scalar path, a batch the vectorised one."""
        interpolant = self.interpolant

        def value(E: np.ndarray) -> Any:
            if np.shape(E) == (3,):
                return interpolant.point(stage, E)[0]
            return interpolant.evaluate(stage, E)

        return value

    def derivatives(self, stage: int, e) -> tuple[float, np.ndarray, np.ndarray]:
        return self.interpolant.point(stage, e)

    def quadratic_model(self, stage: int, e) -> tuple[float, np.ndarray, np.ndarray]:
        """``(V^, g, H+)`` at ``e``: value, gradient and PSD Hessian (see the module docstring)."""
        v, g, H = self.derivatives(stage, e)
        return v, g, psd_part(H)

    # -- construction ------------------------------------------------------------
    @classmethod
    def from_values(
        cls, values: np.ndarray, grid, scenario: Scenario, *, source: str = "table", periodic: bool = True
    ) -> TerminalValue:
        """From stage values ``(S, n_theta, n_x, n_y)``: a period's ``V_0..V_{P-1}`` (``periodic``),
        else a finite horizon's ``V_0..V_N``."""
        Q = scenario.cost.Q
        interp = HermiteValue(
            values, grid, curvature=(float(Q[0][0]), float(Q[1][1])), far=2.0 * _workspace_diagonal(scenario)
        )
        return cls(interp, scenario.cost.horizon, values.shape[0], source=source, periodic=periodic)

    @classmethod
    def from_policy(cls, policy, scenario: Scenario, *, source: str = "policy") -> TerminalValue:
        """From a solved :class:`dp.policy.Policy`, periodic or finite as its horizon says."""
        return cls.from_values(policy.value, policy.grid, scenario, source=source, periodic=policy.horizon.periodic)

    # -- CasADi ----------------------------------------------------------------------
    def casadi_callbacks(self, name: str = "V"):
        """CasADi callbacks ``(e (3), stage (1)) -> V``, ``-> grad V (3)``, ``-> Hessian (3, 3)``, one point cache."""
        return _casadi_point_callbacks(self, name)

    def casadi_function(self, name: str = "V"):
        """A CasADi function ``(e (3), stage (1)) -> V`` with exact gradient and Hessian (a callback)."""
        return _casadi_value_function(self, name)


def _workspace_diagonal(scenario: Scenario) -> float:
    xmin, xmax, ymin, ymax = scenario.limits.workspace
    return math.hypot(xmax - xmin, ymax - ymin)


def resolve_terminal(owner: str, scenario: Scenario, terminal: Any, source: Any = None) -> TerminalValue | None:
    """A controller's options ``terminal`` and ``policy`` read: ``None`` for ``l_T``, else the
    :class:`TerminalValue` (``source``: a policy file, a ready ``TerminalValue``, or ``None`` for the cache).

    ``terminal="gpi"`` asks the ``terminal`` provider of that name (:mod:`mpc.plugins`; the ``dp`` plugin
    solves or loads the scenario's GPI policy exactly as ``--solver gpi`` does)."""
    if terminal == "quadratic":
        return None
    if isinstance(source, TerminalValue):
        return source
    factory = provider("terminal", str(terminal), owner)
    value: TerminalValue = factory(scenario, owner, policy=policy_file(source))
    return value


def policy_file(source: Any) -> str | None:
    """The ``policy`` option as a file for a provider: a path's text, else None (a ready object of another
    service, e.g. a guide, leaves this one to the cache)."""
    return str(source) if isinstance(source, (str, os.PathLike)) else None


# ----------------------------------------------------------------------------- CasADi callbacks
class _PointCache:
    """The last point's ``(v, g, H)``: IPOPT asks for value, gradient and Hessian at the same point."""

    def __init__(self, terminal: TerminalValue):
        self.terminal = terminal
        self.key: tuple | None = None
        self.result: tuple | None = None

    def __call__(self, e: np.ndarray, stage: float):
        key = (float(e[0]), float(e[1]), float(e[2]), int(round(stage)))
        if key != self.key:
            self.result = self.terminal.derivatives(key[3], np.array(key[:3]))
            self.key = key
        return self.result


def _point(arg) -> tuple[np.ndarray, float]:
    """A callback's ``(e, stage)`` from CasADi's raw float64 input buffers (``eval_buffer``: no DM conversions,
    which cost ~20 us a call more)."""
    return np.frombuffer(arg[0], dtype=np.float64), float(np.frombuffer(arg[1], dtype=np.float64)[0])


def _write(res, i: int, value) -> None:
    """Output ``i`` of a callback into its raw buffer (the Hessian is symmetric: column-major is row-major); the
    other outputs, the derivatives with respect to the stage, stay zero (a structurally empty output has no
    buffer)."""
    np.frombuffer(res[i], dtype=np.float64)[:] = np.ravel(value)


def _casadi_value_function(terminal: TerminalValue, name: str):
    import casadi as ca

    cache = _PointCache(terminal)
    keep: list = []  # CasADi holds callbacks by raw pointer: keep the Python objects alive

    Part: Any = _part_callback(cache)

    class Hess(Part):
        def __init__(self):
            super().__init__(f"{name}_hess", 2, (3, 3))

        def get_n_in(self):
            return 4  # e, stage, V (nominal), grad (nominal)

        def get_n_out(self):
            return 2  # d grad / d e, d grad / d stage

        def get_sparsity_in(self, i):
            return ca.Sparsity.dense(1, 3) if i == 3 else super().get_sparsity_in(i)

        def get_sparsity_out(self, i):
            return ca.Sparsity.dense(3, 3) if i == 0 else ca.Sparsity(3, 1)

    class Grad(Part):
        def __init__(self):
            super().__init__(f"{name}_grad", 1, (1, 3))

        def get_n_in(self):
            return 3  # e, stage, V (nominal)

        def get_n_out(self):
            return 2  # dV/de (1x3), dV/dstage (zero)

        def get_sparsity_out(self, i):
            return ca.Sparsity.dense(1, 3) if i == 0 else ca.Sparsity(1, 1)

        def has_jacobian(self):
            return True

        def get_jacobian(self, jname, inames, onames, opts):
            # blocks (output, input): d(dV/de)/{e, stage, V}, d(dV/dstage)/{e, stage, V}; only the first is non-zero
            h = Hess()
            keep.append(h)
            x = [ca.MX.sym(n, self.sparsity_in(i)) for i, n in enumerate(inames[:3])]
            outs = [ca.MX.sym(n, self.sparsity_out(i)) for i, n in enumerate(inames[3:])]
            H = h(x[0], x[1], outs[0][0], outs[0])[0]
            zero = [ca.MX(3, 1), ca.MX(3, 1), ca.MX(1, 3), ca.MX(1, 1), ca.MX(1, 1)]
            return ca.Function(jname, x + outs, [H] + zero, inames, onames, {})

    class Value(Part):
        def __init__(self):
            super().__init__(name, 0, (1, 1))
            self.keep = keep  # lifetime of the derivative callbacks: as long as this function's

        def has_jacobian(self):
            return True

        def get_jacobian(self, jname, inames, onames, opts):
            g = Grad()
            keep.append(g)
            x = [ca.MX.sym(n, self.sparsity_in(i)) for i, n in enumerate(inames[:2])]
            out = ca.MX.sym(inames[2], 1, 1)
            de, dt = g(x[0], x[1], out)
            return ca.Function(jname, x + [out], [de, dt], inames, onames, {})

    return Value()


def _casadi_point_callbacks(terminal: TerminalValue, name: str):
    Part = _part_callback(_PointCache(terminal))
    return Part(f"{name}_value", 0, (1, 1)), Part(f"{name}_grad", 1, (3, 1)), Part(f"{name}_hess", 2, (3, 3))


def _part_callback(cache: _PointCache):
    """The class of a callback ``(e (3), stage (1))`` -> one part of ``cache``'s point: 0 the value, 1 the
    gradient, 2 the Hessian, as an output of ``shape``; a subclass with more inputs (the nominal outputs
    CasADi passes a derivative callback) or outputs (the derivatives with respect to the stage) declares
    them, the extra outputs zero."""
    import casadi as ca

    class Part(ca.Callback):
        def __init__(self, name: str, part: int, shape: tuple[int, int]):
            ca.Callback.__init__(self)
            self.part, self.shape = part, shape
            self.construct(name, {})

        def get_n_in(self):
            return 2

        def get_n_out(self):
            return 1

        def get_sparsity_in(self, i):
            return ca.Sparsity.dense(3, 1) if i == 0 else ca.Sparsity.dense(1, 1)

        def get_sparsity_out(self, i):
            return ca.Sparsity.dense(*self.shape)

        def eval(self, arg):
            out = cache(np.asarray(arg[0]).ravel(), float(arg[1]))[self.part]
            zeros = [ca.DM(self.get_sparsity_out(i)) for i in range(1, self.get_n_out())]
            return [ca.DM(np.reshape(out, self.shape))] + zeros

        def has_eval_buffer(self):
            return True

        def eval_buffer(self, arg, res):
            _write(res, 0, cache(*_point(arg))[self.part])
            return 0

    return Part
