r"""Fast rollouts of the GPI look-ahead policy: the DP's own ``T``-step plan from a state.

The plan
--------
From step ``k`` and world state ``x_0`` the rollout applies the controller's look-ahead law
(:meth:`dp.controller.GPIController.solve`, ``mode="lookahead"``) to the noise-free mean dynamics:

    u_t     = argmin_{u in U_f}  q_{k+t}(x_t, u)                       t = 0, ..., T-1
    x_{t+1} = f(x_t, u_t),   theta wrapped to [-pi, pi)               (mpc.dynamics.unicycle_step)

with the look-ahead value of a control at step ``j`` and state ``x`` (``e = Scenario.error(x, j)``,
``m = m(j, e, u)`` the mean next error of :func:`dp.model.next_mean`, ``s'`` the value stage after
``j``, :meth:`~dp.controller.GPIController.stages`)

    q_j(x, u) = l(0, u) + C_exit (excess_x(m_x) + excess_y(m_y)) + gamma I[W_{s'}](m) + F(m_xy + r_{j+1})
              [+ F_movers(m_xy + r_{j+1}, midpoint, j): the scheduled movers, where the scenario has them]

``l(0, u)`` the control part of the stage cost, ``I`` the trilinear interpolation of
:func:`dp.grid.interpolate` on ``(theta, x, y)`` and ``F`` the collision term of
:class:`dp.collision.CollisionTerm` (:func:`dp.collision.penalty_at`; absent with ``collision_model = "node"``).
The result holds the states ``X`` ``(T+1, 3)``, the controls ``U`` ``(T, 2)`` and the value ``q_t`` of each
stage's chosen control (``q_t = Decision.extras["q"]`` of the controller at ``(k + t, x_t)``).

Structure used
--------------
``U_f`` is a tensor grid ``{v_a} x {w_b}`` (both increasing) and, with ``r = (r_x, r_y, alpha)`` the
reference at step ``j`` and ``r'`` at ``j + 1``, the mean next error separates:

    m_x     = (e_x + r_x) + dt cos(e_theta + alpha) v - r'_x             (v only)
    m_y     = (e_y + r_y) + dt sin(e_theta + alpha) v - r'_y             (v only)
    m_theta = wrap(e_theta + alpha + dt w - alpha')                     (w only)

so the position cells, ``excess`` and ``F`` are evaluated for the ``n_v`` speeds, the heading cells
for the ``n_w`` turn rates, and only the eight-corner sum of ``I`` for all ``n_v n_w`` pairs.  Every
number is computed with the controller's own operations in its own order (the float32 ones in
float32, the corners summed ``0..7``), so ``q`` is the controller's to the bit and the chosen
control (the first minimiser, like :func:`numpy.argmin`) is the same.

Backends and variants
---------------------
``backend="numba"`` runs the whole rollout in one compiled kernel (numba ``@njit``); ``"numpy"`` is a
lean per-stage numpy implementation, ``"auto"`` (default) the first of the two that is installed.  Both
give the same bits.  For ``T = 10`` on the default scenario and preset they take a median 0.07 ms and
0.85 ms (one AMD EPYC core; ``python -m lab.benchmarks.rollout``), the controller's ``solve`` stage by stage
5.4 ms.  numba compiles the kernel on its first call (about 3 s) and caches it on disk (:mod:`dp._numba`).

``after`` picks the law after stage 0: ``"fine"`` (the exact plan), ``"coarse"`` (the look-ahead over
the policy's own control grid ``n_v x n_w``) or ``"lookup"`` (the stored greedy control of the nearest
grid node, ``mode="lookup"``; its ``q`` is NaN).  Stage 0 is always the fine look-ahead, the control
the controller applies.
"""

from __future__ import annotations

import math
from typing import Any, NamedTuple

import numpy as np

from mpc.dynamics import unicycle_step
from mpc.geometry import wrap_angle
from mpc.scenario import Scenario

from ._numba import HAVE_NUMBA, numba
from ._numba import jit as _jit
from .collision import CollisionTerm, mover_penalty, penalty_at
from .controller import GPIController

__all__ = ["HAVE_NUMBA", "PolicyRollout", "RolloutPlan", "numba", "reference_rollout"]

BACKENDS = ("auto", "numba", "numpy")
AFTER = ("fine", "coarse", "lookup")
TWO_PI = 2.0 * math.pi
# (2, 1) columns for the numpy look-ahead's (lo, hi) pairs and (1 - f, f) weights
_LOHI = np.array([[0], [1]])
_SIGN = np.array([[-1.0], [1.0]])
_ONE = np.array([[1.0], [0.0]])


class RolloutPlan(NamedTuple):
    """A rollout: states ``X`` ``(T+1, 3)``, controls ``U`` ``(T, 2)``, look-ahead values ``q`` ``(T,)``."""

    X: np.ndarray
    U: np.ndarray
    q: np.ndarray


class _ControlSet(NamedTuple):
    """A tensor grid of controls for the look-ahead: speeds ``v`` ``(n_v,)``, turn rates ``w`` ``(n_w,)``,
    ``dt w`` and the control cost ``l(0, u)`` ``(n_v, n_w)`` (``w`` fastest, like the flat set)."""

    v: np.ndarray
    w: np.ndarray
    dtw: np.ndarray
    cost: np.ndarray


def _control_set(controls: np.ndarray, cost: np.ndarray, n_v: int, n_w: int, dt: float) -> _ControlSet:
    U = np.asarray(controls, dtype=float)
    v, w = U[::n_w, 0].copy(), U[:n_w, 1].copy()
    grid = np.column_stack([np.repeat(v, n_w), np.tile(w, n_v)])
    if U.shape != (n_v * n_w, 2) or not np.array_equal(grid, U) or (np.diff(v) <= 0).any() or (np.diff(w) <= 0).any():
        raise ValueError(f"the look-ahead's controls are not an increasing {n_v} x {n_w} tensor grid, w fastest")
    return _ControlSet(v, w, dt * w, np.ascontiguousarray(np.asarray(cost, dtype=float).reshape(n_v, n_w)))


def _wrap_twice(a: np.ndarray) -> np.ndarray:
    """``wrap_angle(wrap_angle(a))`` of an increasing array (:func:`mpc.geometry.wrap_angle`, which
    :func:`dp.model.next_mean` and then :meth:`dp.grid.Axis.locate` apply).  Where ``a + pi`` lies in
    ``[0, 2 pi)`` at both ends of an increasing array (so everywhere) the modulo returns its argument
    and is skipped: the same bits, two numpy operations instead of three."""
    b = a + np.pi
    if b[0] >= 0.0 and b[-1] < TWO_PI:
        c = b - np.pi
        b = c + np.pi  # increasing still
        if b[0] >= 0.0 and b[-1] < TWO_PI:
            return b - np.pi
        return np.mod(b, TWO_PI) - np.pi
    c = np.mod(b, TWO_PI) - np.pi
    return np.mod(c + np.pi, TWO_PI) - np.pi


# ----------------------------------------------------------------------------- the compiled kernel
# Plain functions of scalars and arrays; decorated by numba where it is installed (else they run as
# Python, slowly, which the tests use to check the kernel's logic without numba).


@_jit
def _wrap(a):
    return np.mod(a + np.pi, 2.0 * np.pi) - np.pi


@_jit
def _clip(x, lo, hi):
    """``np.clip`` of one number (the same result, the sign of a zero included)."""
    y = x if (x > lo or x != x) else lo
    return y if (y < hi or y != y) else hi


@_jit
def _excess(x, lo, hi):
    """:meth:`dp.grid.Axis.excess` of one number."""
    a = x - hi
    b = lo - x
    return (a if a >= 0.0 else 0.0) + (b if b >= 0.0 else 0.0)


@_jit
def _cell(ext, x, ncell):
    """``(lo, f)`` of :meth:`dp.grid.Axis.locate` for one number already clamped or wrapped onto ``ext``."""
    # searchsorted(ext, x, side="right") - 1: the last node <= x
    a, b = 0, ext.shape[0]
    while a < b:
        mid = (a + b) >> 1
        if x < ext[mid]:
            b = mid
        else:
            a = mid + 1
    lo = a - 1
    if lo < 0:
        lo = 0
    if lo > ncell - 1:
        lo = ncell - 1
    f = _clip((x - ext[lo]) / (ext[lo + 1] - ext[lo]), 0.0, 1.0)
    return lo, f


@_jit
def _nearest(nodes, x, periodic):
    """The node nearest ``x`` (the first of equals), as ``GPIController.solve`` in ``mode="lookup"``."""
    best, i_best = np.inf, 0
    for i in range(nodes.shape[0]):
        d = abs(_wrap(nodes[i] - x)) if periodic else abs(nodes[i] - x)
        if d < best or i == 0:
            best, i_best = d, i
    return i_best


@_jit
def _value_kernel(V, ext_th, ext_x, ext_y, E, out):
    """:func:`dp.grid.interpolate` of one stage's values ``V`` ``(n_th, n_x, n_y)`` at errors ``E`` ``(n, 3)``
    (heading wrapped, positions clamped onto the axes), into ``out`` ``(n,)``."""
    n_th, n_x, n_y = V.shape
    for i in range(E.shape[0]):
        th = _wrap(E[i, 2])
        if th < ext_th[0]:
            th += 2.0 * np.pi
        a, fa = _cell(ext_th, th, n_th)
        b, fb = _cell(ext_x, _clip(E[i, 0], ext_x[0], ext_x[-1]), n_x - 1)
        c, fc = _cell(ext_y, _clip(E[i, 1], ext_y[0], ext_y[-1]), n_y - 1)
        a1 = (a + 1) % n_th
        s = 0.0
        for ia, wa in ((a, 1.0 - fa), (a1, fa)):
            for ib, wb in ((b, 1.0 - fb), (b + 1, fb)):
                s += wa * wb * ((1.0 - fc) * V[ia, ib, c] + fc * V[ia, ib, c + 1])
        out[i] = s


@_jit
def _lookahead(
    x,
    r0,
    r1,
    t_next,
    v,
    w,
    cost,
    W,
    ext_th,
    ext_x,
    ext_y,
    exit_penalty,
    gamma,
    dt,
    has_coll,
    P,
    discs,
    tables,
    cs,
    ci,
    k,
    MV,
    out_u,
):
    """The look-ahead control at step ``k`` and state ``x`` (references ``r0`` now, ``r1`` next) over the tensor
    grid ``v x w``: writes it to ``out_u`` and returns its ``q`` (``MV``: the movers' table, :func:`mover_penalty`)."""
    n_v, n_w = v.shape[0], w.shape[0]
    n_th, n_x, n_y = W.shape[1], W.shape[2], W.shape[3]
    ex = x[0] - r0[0]
    ey = x[1] - r0[1]
    eth = _wrap(x[2] - r0[2])
    X0 = ex + r0[0]
    Y0 = ey + r0[1]
    TH = eth + r0[2]
    c = dt * np.cos(TH)
    s = dt * np.sin(TH)
    x_lo, x_hi, y_lo, y_hi = ext_x[0], ext_x[n_x - 1], ext_y[0], ext_y[n_y - 1]
    # per speed: position cells, exit cost and collision penalty
    ix = np.empty(n_v, np.int64)
    fx = np.empty(n_v)
    iy = np.empty(n_v, np.int64)
    fy = np.empty(n_v)
    base = np.empty(n_v)
    pen = np.zeros(n_v)
    for a in range(n_v):
        mx = (X0 + c * v[a]) - r1[0]
        my = (Y0 + s * v[a]) - r1[1]
        base[a] = exit_penalty * (_excess(mx, x_lo, x_hi) + _excess(my, y_lo, y_hi))
        ix[a], fx[a] = _cell(ext_x, _clip(mx, x_lo, x_hi), n_x - 1)
        iy[a], fy[a] = _cell(ext_y, _clip(my, y_lo, y_hi), n_y - 1)
        if has_coll:  # CollisionTerm.__call__, and CollisionTerm.movers_at where there are movers
            pen[a] = penalty_at(mx + r1[0], my + r1[1], P, discs, tables, cs, ci)
            if MV.shape[1] > 0:
                px, py = mx + r1[0], my + r1[1]
                pen[a] += mover_penalty(px, py, 0.5 * (x[0] + px), 0.5 * (x[1] + py), k, P, MV, tables)
    # per turn rate: heading cells (next_mean wraps, Axis.locate wraps again)
    ith = np.empty(n_w, np.int64)
    jth = np.empty(n_w, np.int64)
    fth = np.empty(n_w)
    th0 = ext_th[0]
    for b in range(n_w):
        mth = _wrap(_wrap((TH + dt * w[b]) - r1[2]))
        if mth < th0:
            mth = mth + 2.0 * np.pi
        ith[b], fth[b] = _cell(ext_th, mth, n_th)
        jth[b] = (ith[b] + 1) % n_th
    # every pair: the eight corners in interpolate's order (bit 0 heading, 1 x, 2 y), then q
    Wt = W[t_next]
    q_best, a_best, b_best = np.inf, 0, 0
    for a in range(n_v):
        x0_, x1_, y0_, y1_ = ix[a], ix[a] + 1, iy[a], iy[a] + 1
        gx0, gx1, gy0, gy1 = 1.0 - fx[a], fx[a], 1.0 - fy[a], fy[a]
        for b in range(n_w):
            t0_, t1_ = ith[b], jth[b]
            g0, g1 = 1.0 - fth[b], fth[b]
            acc = 0.0
            acc += g0 * gx0 * gy0 * Wt[t0_, x0_, y0_]
            acc += g1 * gx0 * gy0 * Wt[t1_, x0_, y0_]
            acc += g0 * gx1 * gy0 * Wt[t0_, x1_, y0_]
            acc += g1 * gx1 * gy0 * Wt[t1_, x1_, y0_]
            acc += g0 * gx0 * gy1 * Wt[t0_, x0_, y1_]
            acc += g1 * gx0 * gy1 * Wt[t1_, x0_, y1_]
            acc += g0 * gx1 * gy1 * Wt[t0_, x1_, y1_]
            acc += g1 * gx1 * gy1 * Wt[t1_, x1_, y1_]
            q = (cost[a, b] + base[a]) + gamma * acc
            if has_coll:
                q += pen[a]
            if q < q_best or (a == 0 and b == 0):
                q_best, a_best, b_best = q, a, b
    out_u[0] = v[a_best]
    out_u[1] = w[b_best]
    return q_best


@_jit
def _rollout_kernel(
    k0,
    x0,
    T,
    ref,
    ref_period,
    ref_start,
    n_stages,
    periodic,
    W,
    ext_th,
    ext_x,
    ext_y,
    exit_penalty,
    gamma,
    dt,
    has_coll,
    P,
    discs,
    tables,
    cs,
    ci,
    MV,
    v0,
    w0,
    cost0,
    v1,
    w1,
    cost1,
    lookup_after,
    policy,
    pcontrols,
    nodes_th,
    nodes_x,
    nodes_y,
):
    """The whole rollout (see the module docstring); row ``i`` of ``ref`` is the reference at step
    ``i`` modulo ``ref_period`` where that is > 0, else at step ``ref_start + i``."""
    X = np.empty((T + 1, 3))
    U = np.empty((T, 2))
    Q = np.empty(T)
    X[0, 0], X[0, 1], X[0, 2] = x0[0], x0[1], x0[2]
    u = np.empty(2)
    for t in range(T):
        k = k0 + t
        if periodic:
            s, s_next = k % n_stages, (k + 1) % n_stages
        else:
            s = min(k, n_stages - 1)
            s_next = s + 1
        i0 = k % ref_period if ref_period > 0 else k - ref_start
        i1 = (k + 1) % ref_period if ref_period > 0 else k + 1 - ref_start
        r0, r1 = ref[i0], ref[i1]
        x = X[t]
        if t == 0 or not lookup_after:
            vv, ww, cc = (v0, w0, cost0) if t == 0 else (v1, w1, cost1)
            Q[t] = _lookahead(
                x, r0, r1, s_next, vv, ww, cc, W, ext_th, ext_x, ext_y, exit_penalty, gamma, dt, has_coll, P, discs,
                tables, cs, ci, k, MV, u,
            )  # fmt: skip
        else:  # the stored greedy control of the nearest node
            ex = x[0] - r0[0]
            ey = x[1] - r0[1]
            eth = _wrap(x[2] - r0[2])
            a = policy[s, _nearest(nodes_th, eth, True), _nearest(nodes_x, ex, False), _nearest(nodes_y, ey, False)]
            u[0], u[1] = pcontrols[a, 0], pcontrols[a, 1]
            Q[t] = np.nan
        U[t, 0], U[t, 1] = u[0], u[1]
        X[t + 1, 0] = x[0] + dt * np.cos(x[2]) * u[0]
        X[t + 1, 1] = x[1] + dt * np.sin(x[2]) * u[0]
        X[t + 1, 2] = _wrap(x[2] + dt * u[1])
    return X, U, Q


# ----------------------------------------------------------------------------- the rollout
class PolicyRollout:
    """The GPI look-ahead policy's ``T``-step plan (module docstring), from a loaded :class:`GPIController`.

    Parameters
    ----------
    controller : GPIController
        Its policy, value tables ``W``, fine control set and collision field are used as they are
        (the rollout is of the look-ahead law whatever the controller's ``mode``).
    backend : {"auto", "numba", "numpy"}
        ``"auto"``: numba where it is installed, else numpy.
    after : {"fine", "coarse", "lookup"}
        The law after stage 0: ``"fine"`` is the exact plan; ``"coarse"`` and ``"lookup"`` are cheaper
        approximations of it (module docstring).
    """

    def __init__(self, controller: GPIController, *, backend: str = "auto", after: str = "fine"):
        if backend not in BACKENDS:
            raise ValueError(f"backend must be one of {', '.join(BACKENDS)}, got {backend!r}")
        if after not in AFTER:
            raise ValueError(f"after must be one of {', '.join(AFTER)}, got {after!r}")
        if backend == "numba" and not HAVE_NUMBA:
            raise ValueError("backend 'numba' needs numba installed (pip install numba)")
        self.backend = ("numba" if HAVE_NUMBA else "numpy") if backend == "auto" else backend
        self.after = after
        c = self.controller = controller
        sc: Scenario = c.scenario
        self.scenario = sc
        self.dt = float(sc.dt)
        o = c.options
        self.fine = _control_set(c.fine_controls, c.fine_control_cost, o.lookahead_v, o.lookahead_w, self.dt)
        g = c.grid
        self.coarse = _control_set(c.controls, c.cost.stage(np.zeros(3), c.controls), g.n_v, g.n_w, self.dt)
        self.tail = self.coarse if after == "coarse" else self.fine
        self.W = np.ascontiguousarray(c.W)  # the controller's own table (no copy)
        ax_th, ax_x, ax_y = c.axes
        self.ext = tuple(np.ascontiguousarray(a._ext, dtype=float) for a in (ax_th, ax_x, ax_y))
        self.spacing = tuple(np.diff(e) for e in self.ext)
        self.nodes = tuple(np.ascontiguousarray(a.nodes, dtype=float) for a in (ax_th, ax_x, ax_y))
        self.exit_penalty = float(c.policy.model.exit_penalty)
        self.gamma = float(c.gamma)
        self.collision: CollisionTerm | None = c.collision
        # the kernel's collision arguments: the term's arrays, or an empty term's where there is none
        term = c.collision or CollisionTerm(sc.replace(obstacles=(), agents=()), 0.0, 0.0)
        self._coll_args = term.args
        self._movers = term.movers
        # the numpy look-ahead's constants: axis bounds, corner offsets, and whether Axis.locate's lift of
        # a heading below the first node, or its clamp of the last cell, can act at all
        ext_th, ext_x, ext_y = self.ext
        n_th, n_x, n_y = self.W.shape[1:]
        self._bounds = (float(ext_x[0]), float(ext_x[-1]), float(ext_y[0]), float(ext_y[-1]))
        self._ny = n_y
        self._xy_off = np.array([[0], [n_y], [1], [n_y + 1]])  # (y, x) bits 00, 01, 10, 11
        self._th_off = np.stack([np.arange(n_th), (np.arange(n_th) + 1) % n_th]) * (n_x * n_y)
        self._lift_heading = bool(ext_th[0] > -math.pi)
        self._clip_heading = not bool(ext_th[-1] > math.pi)
        self.policy = np.ascontiguousarray(c.policy.policy)  # the stored indices as they are (no copy)
        self.V = np.ascontiguousarray(c.policy.value)  # V_t itself (not W_t = B V_t), for value()
        self.controls = np.ascontiguousarray(c.controls, dtype=float)
        self.n_stages = c.horizon.stages
        self.periodic = bool(c.horizon.periodic)
        self.ref_period = int(getattr(sc.reference, "period_steps", 0) or 0)
        self._ref_cap = 4 * sc.steps + 256  # rows of the table of a reference without a period
        self._ref_start = 0
        self._ref = np.zeros((0, 3))
        self._ref_rows: list[tuple[float, float, float]] = []
        if self.ref_period:
            self._set_reference(0, self.ref_period)

    @classmethod
    def from_scenario(
        cls, scenario: Scenario, *, backend: str = "auto", after: str = "fine", **gpi_options: Any
    ) -> PolicyRollout:
        """The rollout of ``GPIController(scenario, **gpi_options)`` (e.g. ``policy="FILE.npz"``, ``preset=``)."""
        return cls(GPIController(scenario, **gpi_options), backend=backend, after=after)

    # -- references: one table, by step (modulo the reference's period where it has one)
    def _set_reference(self, start: int, n: int) -> None:
        self._ref = np.ascontiguousarray(self.scenario.reference_at(np.arange(start, start + n)))
        self._ref_rows = [(float(r[0]), float(r[1]), float(r[2])) for r in self._ref]
        self._ref_start = start

    def _cover(self, k: int, T: int) -> None:
        """Make the table of a reference without a period hold steps ``k .. k + T + 1``: from step 0, grown
        by doubling up to a few runs' length, else (a step far past the run) a window for this call."""
        if self.ref_period or (self._ref_start <= k and k + T + 2 <= self._ref_start + len(self._ref)):
            return
        end = k + T + 2
        if end <= self._ref_cap:
            self._set_reference(0, min(max(end, 2 * len(self._ref), 64), self._ref_cap))
        else:
            self._set_reference(k, T + 2)

    def _stages(self, k: int) -> int:
        """The value stage after step ``k`` (``GPIController.stages(k)[1]``)."""
        if self.periodic:
            return (k + 1) % self.n_stages
        return min(k, self.n_stages - 1) + 1

    def value(self, k: int, E) -> np.ndarray:
        """GPI's value ``V`` at errors ``E`` ``(n, 3)`` of step ``k`` (the stage ``k mod P``, or ``min(k, N)`` on a
        finite horizon): the policy's cost-to-go, read between the nodes as :func:`dp.grid.interpolate` does."""
        E = np.ascontiguousarray(np.atleast_2d(np.asarray(E, dtype=float)))
        t = int(k) % self.n_stages if self.periodic else min(int(k), self.n_stages)
        out = np.empty(len(E))
        ext_th, ext_x, ext_y = self.ext
        _value_kernel(self.V[t], ext_th, ext_x, ext_y, E, out)
        return out

    # -- the rollout
    def rollout(self, k: int, x: np.ndarray, T: int) -> tuple[np.ndarray, np.ndarray]:
        """States ``X`` ``(T+1, 3)`` and controls ``U`` ``(T, 2)`` of the plan from step ``k``, state ``x``."""
        plan = self.plan(k, x, T)
        return plan.X, plan.U

    def plan(self, k: int, x: np.ndarray, T: int) -> RolloutPlan:
        """:meth:`rollout` with each stage's look-ahead value ``q`` (NaN for a ``"lookup"`` stage)."""
        k, T = int(k), int(T)
        if k < 0 or T < 0:
            raise ValueError(f"the step and the horizon must be >= 0, got k={k}, T={T}")
        x0 = np.asarray(x, dtype=float)
        if x0.shape != (3,):
            raise ValueError(f"the state must be (x, y, theta), got shape {x0.shape}")
        if self.backend == "numba":
            return RolloutPlan(*self._kernel(k, x0, T))
        return self._numpy(k, x0, T)

    def _kernel(self, k: int, x0: np.ndarray, T: int):
        self._cover(k, T)
        ext_th, ext_x, ext_y = self.ext
        nth, nx, ny = self.nodes
        f, t = self.fine, self.tail
        return _rollout_kernel(
            k,
            x0,
            T,
            self._ref,
            self.ref_period,
            self._ref_start,
            self.n_stages,
            self.periodic,
            self.W,
            ext_th,
            ext_x,
            ext_y,
            self.exit_penalty,
            self.gamma,
            self.dt,
            self.collision is not None,
            *self._coll_args,
            self._movers,
            f.v,
            f.w,
            f.cost,
            t.v,
            t.w,
            t.cost,
            self.after == "lookup",
            self.policy,
            self.controls,
            nth,
            nx,
            ny,
        )

    # -- numpy: one vectorised look-ahead per stage
    def _numpy(self, k: int, x0: np.ndarray, T: int) -> RolloutPlan:
        self._cover(k, T)
        X = np.empty((T + 1, 3))
        U = np.empty((T, 2))
        Q = np.empty(T)
        X[0] = x0
        px, py, th = (float(c) for c in x0)
        dt = self.dt
        for t in range(T):
            j = k + t
            if t > 0 and self.after == "lookup":
                u0, u1 = self._lookup_numpy(j, px, py, th)
                Q[t] = np.nan
            else:
                u0, u1, Q[t] = self._lookahead_numpy(j, px, py, th, self.fine if t == 0 else self.tail)
            U[t] = u0, u1
            # unicycle_step, theta wrapped
            px, py, th = px + dt * math.cos(th) * u0, py + dt * math.sin(th) * u0, th + dt * u1
            th = ((th + math.pi) % TWO_PI) - math.pi
            X[t + 1] = px, py, th
        return RolloutPlan(X, U, Q)

    def _refs(self, j: int) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
        P, rows = self.ref_period, self._ref_rows
        if P:
            return rows[j % P], rows[(j + 1) % P]
        i = j - self._ref_start
        return rows[i], rows[i + 1]

    def _lookahead_numpy(self, j: int, px: float, py: float, th: float, cs: _ControlSet) -> tuple[float, float, float]:
        """The look-ahead at step ``j`` over ``cs``: ``(v, w, q)``.  Each array holds one value per speed
        or per turn rate (module docstring); shortcuts are taken only where they give the same bits."""
        (r0x, r0y, r0a), (r1x, r1y, r1a) = self._refs(j)
        # Scenario.error and next_mean's e + r_k, in floats (the same IEEE operations)
        X0 = (px - r0x) + r0x
        Y0 = (py - r0y) + r0y
        TH = ((((th - r0a) + math.pi) % TWO_PI) - math.pi) + r0a
        mx = (X0 + (self.dt * math.cos(TH)) * cs.v) - r1x
        my = (Y0 + (self.dt * math.sin(TH)) * cs.v) - r1y
        (ext_th, ext_x, ext_y), (sp_th, sp_x, sp_y) = self.ext, self.spacing
        x_lo, x_hi, y_lo, y_hi = self._bounds
        # m_x, m_y are monotone in v (sorted): strictly inside the axes at both ends, they need no clamp,
        # the last cell no clamp either, and the exit cost is 0 (cost + 0 is cost); otherwise Axis.excess
        # and the clamps of Axis.locate
        mxa, mxb, mya, myb = float(mx[0]), float(mx[-1]), float(my[0]), float(my[-1])
        q = cs.cost
        if x_lo <= min(mxa, mxb) and max(mxa, mxb) < x_hi and y_lo <= min(mya, myb) and max(mya, myb) < y_hi:
            lx = ext_x.searchsorted(mx, "right") - 1
            ly = ext_y.searchsorted(my, "right") - 1
            cx, cy = mx, my
        else:
            exc = np.maximum(mx - x_hi, 0.0) + np.maximum(x_lo - mx, 0.0)
            exc += np.maximum(my - y_hi, 0.0) + np.maximum(y_lo - my, 0.0)
            q = q + (self.exit_penalty * exc)[:, None]
            cx = np.minimum(np.maximum(mx, x_lo), x_hi)  # np.clip, without its overhead
            cy = np.minimum(np.maximum(my, y_lo), y_hi)
            lx = np.minimum(ext_x.searchsorted(cx, "right") - 1, len(ext_x) - 2)
            ly = np.minimum(ext_y.searchsorted(cy, "right") - 1, len(ext_y) - 2)
        # f is in [0, 1] on an open axis by construction, so its clip is a no-op
        fx = (cx - ext_x.take(lx)) / sp_x.take(lx)
        fy = (cy - ext_y.take(ly)) / sp_y.take(ly)
        # heading: next_mean wraps m_theta, Axis.locate wraps it again (and lifts it above the first node)
        ct = _wrap_twice((TH + cs.dtw) - r1a)
        if self._lift_heading:
            ct = np.where(ct < ext_th[0], ct + TWO_PI, ct)
        lt = ext_th.searchsorted(ct, "right") - 1
        if self._clip_heading:
            lt = np.minimum(lt, len(ext_th) - 2)
        ft = (ct - ext_th.take(lt)) / sp_th.take(lt)
        if self._clip_heading:
            ft = np.minimum(ft, 1.0)
        # the eight corners as (4 [y, x bits], 2 [heading bit], n_v, n_w): corner 2 (2 y + x) + heading,
        # summed in order 0..7 (add.reduce along the first axis of a contiguous block adds row by row)
        ixy = (lx * self._ny + ly) + self._xy_off  # (4, n_v)
        it = self._th_off.take(lt, axis=1)  # (2, n_w): lo, (lo + 1) mod n_theta, times the heading stride
        idx = ixy[:, None, :, None] + it[None, :, None, :]
        wt = ft * _SIGN + _ONE  # (1 - f, f): 1 + (-f) is 1 - f and f + 0 is f
        wx = fx * _SIGN + _ONE
        wy = fy * _SIGN + _ONE
        wts = (wt[None, :, None, :] * wx[:, None, :, None])[None] * wy[:, None, None, :, None]  # (y, x, th, v, w)
        terms = wts.reshape(8, -1) * self.W[self._stages(j)].reshape(-1).take(idx.reshape(8, -1))
        q = q + self.gamma * np.add.reduce(terms, axis=0).reshape(q.shape)
        if self.collision is not None:
            q += self.collision(mx + r1x, my + r1y)[:, None]
            if self.collision.n_movers:
                ex, ey = mx + r1x, my + r1y
                q += self.collision.movers_at(j, ex, ey, 0.5 * (px + ex), 0.5 * (py + ey))[:, None]
        i = int(q.argmin())
        a, b = divmod(i, len(cs.w))
        return float(cs.v[a]), float(cs.w[b]), float(q.flat[i])

    def _lookup_numpy(self, j: int, px: float, py: float, th: float) -> tuple[float, float]:
        (r0x, r0y, r0a), _ = self._refs(j)
        e = (px - r0x, py - r0y, float(wrap_angle(th - r0a)))
        n_th, n_x, n_y = self.nodes
        node = (
            int(np.argmin(np.abs(wrap_angle(n_th - e[2])))),
            int(np.argmin(np.abs(n_x - e[0]))),
            int(np.argmin(np.abs(n_y - e[1]))),
        )
        s = j % self.n_stages if self.periodic else min(j, self.n_stages - 1)
        a = int(self.policy[(s,) + node])
        return float(self.controls[a, 0]), float(self.controls[a, 1])


def reference_rollout(controller: GPIController, k: int, x: np.ndarray, T: int) -> RolloutPlan:
    """The same plan by calling ``controller.solve`` stage by stage (slow; the definition the tests hold
    :class:`PolicyRollout` to)."""
    X = [np.asarray(x, dtype=float)]
    U, Q = [], []
    for t in range(T):
        d = controller.solve(k + t, X[-1])
        U.append(d.u)
        Q.append(d.extras["q"])
        nxt = unicycle_step(X[-1], d.u, controller.scenario.dt)
        nxt[2] = wrap_angle(nxt[2])
        X.append(nxt)
    return RolloutPlan(np.array(X), np.array(U).reshape(T, 2), np.array(Q, dtype=float))
