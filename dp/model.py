"""The tracking problem as an MDP on the grid of :mod:`dp.grid`, with structured transitions.

States and stages
-----------------
A state is ``(t, e)``: a stage ``t`` and the error ``e = (e_x, e_y, e_theta)`` on the grid of
:mod:`dp.grid`.  How stages chain is the :class:`Horizon` (:func:`horizon_of` picks it):

- *periodic* (the reference repeats every ``P = period_steps`` steps and the run lasts at least
  one period): ``t = k mod P`` and stage ``t`` leads to ``t + 1 mod P``, a cycle of ``P`` stages;
  the discounted infinite-horizon problem (``gamma < 1``).
- *finite* (``period_steps = 0``, or a run of ``N < P`` steps): ``t = k``, stages ``0..N`` with
  ``N`` the run's length, decisions at ``0..N-1`` and the terminal cost at ``N``.

Bellman equation
----------------
With controls ``u`` on the control grid and discount ``gamma``,

    V(t, e) = min_u  c(t, e, u) + gamma * E[ V(t+1, m(t, e, u) + w) ],     w ~ N(0, diag(sigma^2))
    V(N, e) = l_T(e)  [+ K(N, e) with the node model]                     (finite horizon only)

where ``m`` is the noise-free next error from :func:`mpc.dynamics.error_step` (angle wrapped with
:func:`mpc.geometry.wrap_angle`), ``l_T`` is :meth:`mpc.cost.TrackingCost.terminal` and the stage
cost is

    c(t, e, u) = l(e, u)                                    (mpc.cost.TrackingCost.stage)
               + C_exit * (excess_x(m) + excess_y(m))           (mean leaves the grid, metres)
               + F(m_xy + r_{t+1})        collision_model "next" (default, dp.collision)
               | K(t, e) = C_coll * [clearance(p~ + r_t) < safety_margin]       "node"

The periodic problem is a fixed point (solved by the iterations of :mod:`dp.solvers`); the
finite one is solved exactly by one backward sweep ``t = N-1, ..., 0`` (backward induction),
and ``gamma = 1`` is allowed there.

Collisions.  ``F`` (:class:`dp.collision.CollisionField`) charges the transition for where it
leads: ``C_coll`` (``collision_penalty``, 100) if the mean next position is within the safety
margin, plus ``C_contact`` (``contact_penalty``, 3000) times the probability that the noisy
next position leaves the free space.  It is evaluated at the continuous mean, so an obstacle is
as sharp on the coarse outer nodes as near zero error.  The ``node`` model (the earlier one)
charges grid states within the margin; interpolation then spreads that penalty about one cell
beyond the margin.  The control-dependent part ``l(0, u) + C_exit (...) + F`` is
:meth:`GridMDP.add_control_cost`, the one place it is written for every array layout.

Far from the reference.  The default grid's position axes extend to the workspace's size
(outer nodes, :mod:`dp.grid`), so every error of a robot inside the default workspace is on
the grid.  An error beyond the axes (a larger workspace) is not clamped silently: its
interpolation point is held at the boundary, ``C_exit`` is charged per metre outside (which
pulls the mean back toward the grid), and the controller reports the step (``off_grid``).

Transitions
-----------
The expectation is approximated in two exact-moment steps:

1. *Noise on the nodes.*  ``W_{t+1} = B V_{t+1}`` with ``B = B_theta (x) B_x (x) B_y`` the
   separable node-to-node kernel of :meth:`dp.grid.Axis.noise_kernel`: each row is
   non-negative, sums to one and has mean ``x_i`` and variance ``sigma^2`` on its axis.
   An axis whose noise moves less than ``noise_cutoff`` of the probability to a neighbour
   is treated as noise-free: the grid cannot resolve it, and the interpolation's own spread,
   up to ``h^2 / 4`` on a cell of width ``h``, is larger than ``sigma^2``.
2. *Mean between nodes.*  ``E[V(t+1, m + w)] ~= I[W_{t+1}](m)``, multilinear interpolation
   at the mean.  Its weights reproduce linear functions, so the row's mean is exactly ``m``.

So the transition row of ``(t, e, u)`` is ``p(t+1, j) = sum_i phi_i(m) B[i, j]``: non-negative,
summing to one, with mean ``m`` (for ``m`` inside the grid and at least one cell from its
edge; at the edge ``B``'s clamping biases it inward by under ``sigma^2 / (2h)``).

*Leaving the grid.*  A mean outside the position range is held on the boundary for the
interpolation (the robot is treated as being at the boundary) and the stage cost is charged
``C_exit`` per metre outside.  The heading axis is the full circle, so it cannot be left.

Structure
---------
``m_xy - e_xy = dt v (cos(e_theta + alpha_t), sin(e_theta + alpha_t)) + r_t - r_{t+1}``
depends on ``(t, e_theta, v)`` only and ``m_theta`` on ``(t, e_theta, w)`` only.  So for a fixed
stage, heading node and control the interpolation is one *fixed* 1-D interpolation matrix
per position axis, applied to a whole ``(n_x, n_y)`` slab: the Bellman backup of a stage is

    Q[i_th, v, w] = gamma * M_x[i_th, v] (W_theta[i_th, w]) M_y[i_th, v]'  + costs

with ``W_theta[i_th, w]`` the heading-interpolated slab of ``W_{t+1}``: two batched matrix
products (BLAS) per stage instead of ``states x controls x 8`` gathers, and no transition
matrix is ever stored.  :meth:`GridMDP.to_sparse` materialises the same rows as a scipy
sparse matrix (for tests and for QuantEcon) on small grids.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from functools import cached_property
from typing import Any

import numpy as np
import scipy.sparse as sp

from mpc.cost import TrackingCost
from mpc.dynamics import error_step
from mpc.geometry import wrap_angle
from mpc.scenario import Scenario

from .collision import CollisionField
from .grid import GridError, GridSpec
from .solvers import SparseMDP

DEFAULT_GAMMA = 0.99
DEFAULT_COLLISION_PENALTY = 100.0
DEFAULT_EXIT_PENALTY = 100.0  # per metre the mean lies outside the position grid
DEFAULT_NOISE_CUTOFF = 1e-2
DEFAULT_CONTACT_PENALTY = 3000.0  # expected cost of a step that leaves the free space
COLLISION_MODELS = ("next", "node")
MAX_MODEL_BYTES = 8 * 2**30  # refuse grids whose arrays would need more memory than this


@dataclass(frozen=True)
class ModelOptions:
    """Everything besides the scenario, grid and horizon that changes the MDP."""

    gamma: float = DEFAULT_GAMMA  # discount; 1 only on a finite horizon
    collision_penalty: float = DEFAULT_COLLISION_PENALTY  # C_coll, per stage within the safety margin
    exit_penalty: float = DEFAULT_EXIT_PENALTY  # C_exit, per metre the mean leaves the grid
    noise_cutoff: float = DEFAULT_NOISE_CUTOFF  # below this neighbour probability an axis is noise-free
    collision_model: str = "next"  # "next": at the mean next position (dp.collision); "node"
    contact_penalty: float = DEFAULT_CONTACT_PENALTY  # C_contact, expected, of leaving the free space ("next")

    def __post_init__(self):
        if self.collision_model not in COLLISION_MODELS:
            raise GridError(
                f"collision_model must be one of {', '.join(COLLISION_MODELS)}, got {self.collision_model!r}"
            )
        g = float(self.gamma)
        if not 0.0 < g <= 1.0:
            raise GridError(f"gamma must be in (0, 1], got {self.gamma!r}")
        object.__setattr__(self, "gamma", g)
        for name in ("collision_penalty", "exit_penalty", "noise_cutoff", "contact_penalty"):
            v = float(getattr(self, name))
            if not (math.isfinite(v) and v >= 0):
                raise GridError(f"{name} must be a finite number >= 0, got {getattr(self, name)!r}")
            object.__setattr__(self, name, v)

    def to_dict(self) -> dict[str, float | str]:
        return {
            "gamma": self.gamma,
            "collision_penalty": self.collision_penalty,
            "exit_penalty": self.exit_penalty,
            "noise_cutoff": self.noise_cutoff,
            "collision_model": self.collision_model,
            "contact_penalty": self.contact_penalty,
        }


@dataclass(frozen=True)
class Horizon:
    """How the stages chain: a cycle of ``stages`` (periodic), or ``stages`` decisions and a terminal stage."""

    stages: int  # P (periodic) or N (finite)
    periodic: bool

    def __post_init__(self):
        if isinstance(self.stages, bool) or not isinstance(self.stages, (int, np.integer)) or self.stages < 1:
            raise GridError(f"a horizon needs at least one stage, got {self.stages!r}")
        object.__setattr__(self, "stages", int(self.stages))
        object.__setattr__(self, "periodic", bool(self.periodic))

    @property
    def n_values(self) -> int:
        """Rows of a value array: ``P``, or ``N + 1`` with the terminal stage."""
        return self.stages if self.periodic else self.stages + 1

    def describe(self) -> str:
        return (
            f"the periodic problem (period {self.stages} steps)"
            if self.periodic
            else f"a finite horizon of {self.stages} steps"
        )

    def to_dict(self) -> dict[str, Any]:
        return {"stages": self.stages, "periodic": self.periodic}


def horizon_of(scenario: Scenario) -> Horizon:
    """Periodic if the reference repeats and the run lasts at least one period, else the run's finite horizon."""
    P = int(getattr(scenario.reference, "period_steps", 0) or 0)
    if P > 0 and scenario.steps >= P:
        return Horizon(P, periodic=True)
    return Horizon(scenario.steps, periodic=False)


def check_model(scenario: Scenario, grid: GridSpec, options: ModelOptions, horizon: Horizon | None = None) -> Horizon:
    """Raise :class:`GridError` if this scenario, grid and options cannot make an MDP; return its horizon."""
    horizon = horizon or horizon_of(scenario)
    if horizon.periodic and not options.gamma < 1.0:
        raise GridError(f"gamma must be < 1 for the periodic (infinite-horizon) problem, got {options.gamma:g}")
    nth, nx, ny = grid.stage_shape
    # the largest arrays: one stage's Q values (float32 and its float64 temporaries) and the
    # periodic problem's interpolation operators
    stage_bytes = 12 * nth * nx * ny * grid.n_controls
    ops_bytes = 4 * horizon.stages * nth * grid.n_v * (nx * nx + ny * ny) if horizon.periodic else 0
    if stage_bytes + ops_bytes > MAX_MODEL_BYTES:
        raise GridError(
            f"the grid is too large: {nth} x {nx} x {ny} states x {grid.n_controls} controls x "
            f"{horizon.stages} stages needs about {(stage_bytes + ops_bytes) / 2**30:.1f} GiB; "
            f"lower n_x, n_y, n_theta, n_far, n_v or n_w"
        )
    return horizon


@dataclass
class StageCosts:
    """The parts of ``c(t, e, u)`` (and of ``V(N, .)``); they broadcast to ``(t, n_th, n_v, n_x, n_w, n_y)``."""

    state: np.ndarray  # (n_th, n_x, n_y)          l(e, 0)
    collision: np.ndarray  # (n_values, n_x, n_y)      C_coll where the position is not clear
    control: np.ndarray  # (n_v, n_w)                l(0, u)
    exit_x: np.ndarray  # (stages, n_th, n_v, n_x)  C_exit * excess of m_x
    exit_y: np.ndarray  # (stages, n_th, n_v, n_y)
    terminal: np.ndarray  # (n_th, n_x, n_y)          l_T(e)


class GridMDP:
    """The discretised tracking MDP of one scenario, grid, :class:`ModelOptions` and :class:`Horizon`.

    Solver interface (see :mod:`dp.solvers`): ``n_stages``, ``cyclic``, ``stage_shape``, ``gamma``,
    ``next_stage(t)``, ``backup(t, V_next)``, ``evaluator(policy)``, ``initial_value()``.
    Value arrays are ``(n_values, n_theta, n_x, n_y)`` (``n_values`` = ``P``, or ``N + 1`` with the
    terminal stage); a policy is ``(n_stages, n_theta, n_x, n_y)`` control indices (``w`` fastest).
    """

    def __init__(
        self,
        scenario: Scenario,
        grid: GridSpec,
        options: ModelOptions | None = None,
        dtype=np.float32,
        horizon: Horizon | None = None,
    ):
        t0 = time.perf_counter()
        self.scenario = scenario
        self.grid = grid
        self.options = options or ModelOptions()
        self.horizon = check_model(scenario, grid, self.options, horizon)
        self.cyclic = self.horizon.periodic
        self.gamma = self.options.gamma
        self.dtype = np.dtype(dtype)
        S = self.n_stages = self.horizon.stages
        self.n_values = self.horizon.n_values
        self.cost = TrackingCost.from_weights(scenario.cost)
        ax_th, ax_x, ax_y = grid.theta_axis, grid.x_axis, grid.y_axis
        self.axes = (ax_th, ax_x, ax_y)
        self.stage_shape: tuple[int, ...] = grid.stage_shape
        self.controls = grid.controls(scenario)
        nv, nw = grid.n_v, grid.n_w
        self.n_controls = nv * nw
        th, xs, ys = ax_th.nodes, ax_x.nodes, ax_y.nodes
        dt = scenario.dt
        # references r_0..r_S (periodic: r_P = r_0)
        refs = scenario.reference_at(np.arange(S + 1))
        self.refs = refs

        # -- mean next error, via the shared error dynamics (batched over (t, theta, v, w)) ----
        E = np.zeros((1, th.size, 1, 1, 3))
        E[..., 2] = th[None, :, None, None]
        U = self.controls.reshape(1, 1, nv, nw, 2)
        r0 = refs[:S].reshape(S, 1, 1, 1, 3)
        r1 = refs[1:].reshape(S, 1, 1, 1, 3)
        m = error_step(E, U, r0, r1, dt)  # (S, n_th, n_v, n_w, 3), e_xy = 0
        dxy = m[:, :, :, 0, :2]  # (S, n_th, n_v, 2): independent of w
        mth = wrap_angle(m[:, :, 0, :, 2])  # (S, n_th, n_w):  independent of v
        if not (
            np.allclose(m[..., :2], dxy[:, :, :, None, :])
            and np.allclose(wrap_angle(m[..., 2] - mth[:, :, None, :]), 0.0)
        ):
            raise GridError(
                "the error dynamics do not have the assumed structure (displacement in "
                "(t, e_theta, v), heading in (t, e_theta, w))"
            )
        self.th_lo, self.th_hi, self.th_f = ax_th.locate(mth)  # (S, n_th, n_w)
        mx = xs[None, None, None, :] + dxy[..., 0, None]  # (S, n_th, n_v, n_x)
        my = ys[None, None, None, :] + dxy[..., 1, None]
        self.x_lo, self.x_hi, self.x_f = ax_x.locate(mx)
        self.y_lo, self.y_hi, self.y_f = ax_y.locate(my)

        # -- costs ----------------------------------------------------------------------------
        Eg = np.zeros(self.stage_shape + (3,))
        Eg[..., 0] = xs[None, :, None]
        Eg[..., 1] = ys[None, None, :]
        Eg[..., 2] = th[:, None, None]
        state = self.cost.stage(Eg, np.zeros(2))
        pos = np.stack(np.meshgrid(xs, ys, indexing="ij"), axis=-1)  # (n_x, n_y, 2)
        C = self.options.collision_penalty
        if self.options.collision_model == "node":
            clear = scenario.clearance(pos[None] + refs[: self.n_values, None, None, :2])  # (n_values, n_x, n_y)
            collision = np.where(clear < scenario.safety_margin, C, 0.0)
            self.collision_field = None
        else:  # charged on the transition instead: next_collision(t)
            collision = np.zeros((self.n_values,) + pos.shape[:2])
            self.collision_field = CollisionField(scenario, C, self.options.contact_penalty)
            self._next_xy = (dxy + refs[1:, None, None, :2]).astype(np.float32)  # (S, n_th, n_v, 2)
        control = self.cost.stage(np.zeros(3), self.controls).reshape(nv, nw)
        ce = self.options.exit_penalty
        self.costs = StageCosts(
            state=state,
            collision=collision,
            control=control,
            exit_x=ce * ax_x.excess(mx),
            exit_y=ce * ax_y.excess(my),
            terminal=self.cost.terminal(Eg),
        )

        # -- noise kernels on the nodes -----------------------------------------------------------
        self.kernels = noise_kernels(scenario, grid, self.options.noise_cutoff)
        self.build_s = time.perf_counter() - t0

    # ------------------------------------------------------------------ sizes
    @property
    def n_states(self) -> int:
        """Grid states of every value stage (the terminal one included)."""
        return self.n_values * int(np.prod(self.stage_shape))

    def next_stage(self, t: int) -> int:
        return (t + 1) % self.n_stages if self.cyclic else t + 1

    def terminal_value(self) -> np.ndarray:
        """``V(N, .) = l_T + C_coll [not clear]`` of a finite horizon, ``(n_th, n_x, n_y)``."""
        return (self.costs.terminal + self.costs.collision[self.n_stages][None]).astype(self.dtype)

    def initial_value(self) -> np.ndarray:
        """Periodic: every stage's cheapest immediate cost, as if repeated forever (a starting guess).
        Finite: zeros, with the terminal value at stage ``N`` (one backward sweep makes it exact)."""
        c = self.costs
        if not self.cyclic:
            V = np.zeros((self.n_values,) + self.stage_shape, dtype=self.dtype)
            V[-1] = self.terminal_value()
            return V
        v0 = (c.state[None] + c.collision[:, None] + c.control.min()) / (1.0 - self.gamma)
        return v0.astype(self.dtype)

    # ------------------------------------------------------------------ operators
    def blur(self, V_next: np.ndarray) -> np.ndarray:
        """``W = B V`` for one stage ``(n_th, n_x, n_y)`` (the noise on the nodes)."""
        return apply_kernels(self.kernels, V_next)

    def interpolation(self, stages) -> tuple[np.ndarray, np.ndarray]:
        """Dense 1-D interpolation matrices of ``stages`` (a slice or index array): ``gamma M_x``
        ``(., n_th, n_v, x_out, x_in)`` and ``M_y'`` ``(., n_th, n_v, y_in, y_out)``."""
        nth, nx, ny = self.stage_shape
        nv, g = self.grid.n_v, self.gamma
        x_lo, x_hi, x_f = self.x_lo[stages], self.x_hi[stages], self.x_f[stages]
        y_lo, y_hi, y_f = self.y_lo[stages], self.y_hi[stages], self.y_f[stages]
        S = x_lo.shape[0]
        Mx = np.zeros((S, nth, nv, nx, nx), dtype=self.dtype)
        t, i, v, o = np.ogrid[:S, :nth, :nv, :nx]
        Mx[t, i, v, o, x_lo] = g * (1.0 - x_f)
        Mx[t, i, v, o, x_hi] += g * x_f
        MyT = np.zeros((S, nth, nv, ny, ny), dtype=self.dtype)
        t, i, v, o = np.ogrid[:S, :nth, :nv, :ny]
        MyT[t, i, v, y_lo, o] = 1.0 - y_f
        MyT[t, i, v, y_hi, o] += y_f
        return Mx, MyT

    @cached_property
    def _interp(self) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`interpolation` of every stage, built once (the periodic problem sweeps many times;
        ~100 MB in float32 on the default grid)."""
        return self.interpolation(slice(None))

    def prepare(self) -> GridMDP:
        """Build now what the periodic problem keeps for every stage (so a build time counts it)."""
        if self.cyclic:
            self._interp  # noqa: B018
            if self.collision_field is not None:
                self._next_collision_all  # noqa: B018
        return self

    def _stage_interp(self, t: int) -> tuple[np.ndarray, np.ndarray]:
        if self.cyclic:
            Mx, MyT = self._interp
            return Mx[t], MyT[t]
        Mx, MyT = self.interpolation(slice(t, t + 1))  # a finite horizon uses each stage once
        return Mx[0], MyT[0]

    def next_collision(self, t: int) -> np.ndarray | None:
        """``C_coll P(collision at m + r_{t+1} + w)`` of stage ``t`` (:mod:`dp.collision`), ``(n_th, n_v, n_x, n_y)``
        float32; ``None`` with the ``node`` model.  Kept for every stage when the stages cycle."""
        if self.collision_field is None:
            return None
        if self.cyclic:
            return self._next_collision_all[t]
        return self._next_collision_of(t)

    def _next_collision_of(self, t: int) -> np.ndarray:
        assert self.collision_field is not None  # only the "next" model asks
        shift = self._next_xy[t]
        xs, ys = self.axes[1].nodes, self.axes[2].nodes
        return self.collision_field.on_grid(xs + shift[..., 0, None], ys + shift[..., 1, None])

    @cached_property
    def _next_collision_all(self) -> np.ndarray:
        nth, nx, ny = self.stage_shape
        out = np.empty((self.n_stages, nth, self.grid.n_v, nx, ny), dtype=np.float32)
        for t in range(self.n_stages):  # one stage at a time keeps the temporaries small
            out[t] = self._next_collision_of(t)
        return out

    def add_control_cost(self, out: np.ndarray, t: int, th, v, w, x, y) -> np.ndarray:
        """``out += l(0, u) + C_exit (excess_x(m) + excess_y(m)) [+ next_collision]``, the control-dependent
        part of ``c`` at stage ``t``.

        ``th, v, w, x, y`` are node and control indices that broadcast to ``out``'s shape: open
        grids (``np.ix_``-style) for a whole stage in any axis order, or full index arrays for one
        control per state.  Each term is cast to ``out``'s dtype before it is added.
        """
        c = self.costs
        out += (pick(c.control, v, w) + pick(c.exit_x[t], th, v, x)).astype(out.dtype, copy=False)
        rest = pick(c.exit_y[t], th, v, y).astype(out.dtype, copy=False)
        nc = self.next_collision(t)
        if nc is not None:  # summed first: one pass over ``out`` instead of two
            rest = rest + pick(nc, th, v, x, y).astype(out.dtype, copy=False)
        out += rest
        return out

    def q_values(self, t: int, V_next: np.ndarray) -> np.ndarray:
        """``Q[i_th, v, x, w, y]`` of stage ``t`` given the next stage's values ``(n_th, n_x, n_y)``,
        without the control-independent part :meth:`stage_cost_const`."""
        A = self.expected_next(t, V_next)
        i_th, i_v, i_x, i_w, i_y = self._backup_grid
        return self.add_control_cost(A, t, i_th, i_v, i_w, i_x, i_y)

    def expected_next(self, t: int, V_next: np.ndarray) -> np.ndarray:
        """``gamma I[B V_{t+1}](m(t, e, u))`` for every node and control of stage ``t``, laid out
        ``(n_th, n_v, n_x, n_w, n_y)``: the expectation part of the backup (a new array)."""
        nth, nx, ny = self.stage_shape
        nv, nw = self.grid.n_v, self.grid.n_w
        W = self.blur(np.asarray(V_next, dtype=self.dtype))
        f = self.th_f[t].astype(self.dtype)[..., None, None]  # (n_th, n_w, 1, 1)
        Wth = W[self.th_lo[t]]
        Wth += f * (W[self.th_hi[t]] - Wth)  # (n_th, n_w, n_x, n_y)
        Mx, MyT = self._stage_interp(t)
        # x: (n_th, n_v*n_x, n_x) @ (n_th, n_x, n_w*n_y)  ->  (n_th, n_v, n_x, n_w, n_y)
        A = np.matmul(Mx.reshape(nth, nv * nx, nx), Wth.transpose(0, 2, 1, 3).reshape(nth, nx, nw * ny))
        # y: (n_th, n_v, n_x*n_w, n_y) @ (n_th, n_v, n_y, n_y)
        return np.matmul(A.reshape(nth, nv, nx * nw, ny), MyT).reshape(nth, nv, nx, nw, ny)

    @cached_property
    def _backup_grid(self) -> tuple[np.ndarray, ...]:
        nth, nx, ny = self.stage_shape
        return open_grid(nth, self.grid.n_v, nx, self.grid.n_w, ny)

    def stage_cost_const(self, t: int) -> np.ndarray:
        """The control-independent part of ``c``: ``l(e, 0) + C_coll [not clear]``, ``(n_th, n_x, n_y)``."""
        return self.costs.state + self.costs.collision[t][None]

    def backup(self, t: int, V_next: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Bellman backup of stage ``t``: ``(V_t, greedy control index)``, each ``(n_th, n_x, n_y)``."""
        nth, nx, ny = self.stage_shape
        A = self.q_values(t, V_next)  # (th, v, x, w, y)
        Q = np.ascontiguousarray(A.transpose(0, 2, 4, 1, 3)).reshape(nth, nx, ny, self.n_controls)
        pol = Q.argmin(axis=-1)
        val = np.take_along_axis(Q, pol[..., None], axis=-1)[..., 0]
        return val + self.stage_cost_const(t).astype(self.dtype), pol.astype(np.int32)

    # ------------------------------------------------------------------ fixed-policy rows
    def policy_rows(self, t: int, pol: np.ndarray):
        """For policy ``pol`` of stage ``t`` ``(n_th, n_x, n_y)``: the 8 interpolation corners
        (flat indices into the next stage, weights) ``(n, 8)`` each, and the stage cost ``(n,)``."""
        nth, nx, ny = self.stage_shape
        nw = self.grid.n_w
        iv, iw = np.divmod(pol, nw)
        TH, X, Y = np.meshgrid(np.arange(nth), np.arange(nx), np.arange(ny), indexing="ij")
        tl, th_, tf = self.th_lo[t][TH, iw], self.th_hi[t][TH, iw], self.th_f[t][TH, iw]
        xl, xh, xf = self.x_lo[t][TH, iv, X], self.x_hi[t][TH, iv, X], self.x_f[t][TH, iv, X]
        yl, yh, yf = self.y_lo[t][TH, iv, Y], self.y_hi[t][TH, iv, Y], self.y_f[t][TH, iv, Y]
        idx = np.empty(pol.shape + (8,), dtype=np.int64)
        wts = np.empty(pol.shape + (8,))
        for c in range(8):  # the 8 corners of a cell
            a, b, d = (c >> 2) & 1, (c >> 1) & 1, c & 1
            idx[..., c] = (np.where(a, th_, tl) * nx + np.where(b, xh, xl)) * ny + np.where(d, yh, yl)
            wts[..., c] = (tf if a else 1 - tf) * (xf if b else 1 - xf) * (yf if d else 1 - yf)
        cost = self.add_control_cost(self.stage_cost_const(t), t, TH, iv, iw, X, Y)
        return idx.reshape(-1, 8), wts.reshape(-1, 8), cost.reshape(-1)

    def evaluator(self, policy: np.ndarray) -> PolicyEvaluator:
        return PolicyEvaluator(self, policy)

    # ------------------------------------------------------------------ materialised rows
    def _axis_rows(self):
        """Per-axis transition weights (interpolation then node kernel), dense over the next nodes."""
        ax_th, ax_x, ax_y = self.axes
        Bth, Bx, By = self.kernels

        def rows(ax, lo, hi, f, B):
            R = np.zeros(lo.shape + (ax.n,))
            np.put_along_axis(R, lo[..., None], (1.0 - f)[..., None], axis=-1)
            np.put_along_axis(R, hi[..., None], np.take_along_axis(R, hi[..., None], axis=-1) + f[..., None], axis=-1)
            return R if B is None else R @ B

        return (
            rows(ax_th, self.th_lo, self.th_hi, self.th_f, Bth),  # (S, th, w, th')
            rows(ax_x, self.x_lo, self.x_hi, self.x_f, Bx),  # (S, th, v, x, x')
            rows(ax_y, self.y_lo, self.y_hi, self.y_f, By),
        )  # (S, th, v, y, y')

    def to_sparse(self, max_nnz: float = 5e8) -> SparseMDP:
        """The same MDP as explicit state-action rows (QuantEcon's ``s_indices``/``a_indices`` form).

        Rows are ordered state-major (state = ``((t n_th + i_th) n_x + i_x) n_y + i_y``), control
        fastest; ``P`` is CSR ``(n_states * n_controls, n_states)``.  A finite horizon's terminal
        stage ``N`` becomes absorbing states that cost ``(1 - gamma) V(N, .)`` a step under every
        control, so the one-stage tabular MDP's fixed point is the finite-horizon value (``gamma < 1``).
        """
        if not self.cyclic and not self.gamma < 1.0:
            raise GridError(
                "to_sparse: a finite horizon is exported with an absorbing terminal stage, which needs gamma < 1"
            )
        Rth, Rx, Ry = self._axis_rows()

        def compact(R):
            k = int((R > 0).sum(-1).max())
            idx = np.argsort(-R, axis=-1, kind="stable")[..., :k]
            return idx, np.take_along_axis(R, idx, axis=-1)

        (jth, pth), (jx, px), (jy, py) = compact(Rth), compact(Rx), compact(Ry)
        kth, kx, ky = jth.shape[-1], jx.shape[-1], jy.shape[-1]
        nth, nx, ny = self.stage_shape
        nv, nw = self.grid.n_v, self.grid.n_w
        ns = nth * nx * ny
        K = kth * kx * ky
        L = self.n_states * self.n_controls
        if max_nnz < L * K:
            raise GridError(f"to_sparse: {L:,} rows x {K} entries is too large to materialise; use a smaller grid")
        S = self.n_stages
        data = np.zeros((self.n_values, nth, nx, ny, nv, nw, kth, kx, ky))
        cols = np.zeros(data.shape, dtype=np.int32)
        costs = np.empty((self.n_values, nth, nx, ny, nv, nw))
        i_th, i_x, i_y, i_v, i_w = np.ix_(*map(np.arange, (nth, nx, ny, nv, nw)))
        for t in range(S):  # one stage at a time keeps the temporaries small
            base = self.next_stage(t) * ns
            # dims: th, x, y, v, w, kth, kx, ky
            a_th = pth[t][:, None, None, None, :, :, None, None]  # (th,1,1,1,w,kth,1,1)
            a_x = px[t].transpose(0, 2, 1, 3)[:, :, None, :, None, None, :, None]  # (th,x,1,v,1,1,kx,1)
            a_y = py[t].transpose(0, 2, 1, 3)[:, None, :, :, None, None, None, :]  # (th,1,y,v,1,1,1,ky)
            data[t] = a_th * a_x * a_y
            j_th = jth[t][:, None, None, None, :, :, None, None]
            j_x = jx[t].transpose(0, 2, 1, 3)[:, :, None, :, None, None, :, None]
            j_y = jy[t].transpose(0, 2, 1, 3)[:, None, :, :, None, None, None, :]
            cols[t] = base + (j_th * nx + j_x) * ny + j_y
            costs[t] = self.stage_cost_const(t)[..., None, None]
            self.add_control_cost(costs[t], t, i_th, i_v, i_w, i_x, i_y)
        if not self.cyclic:  # the terminal stage: each state stays put
            data[S, ..., 0, 0, 0] = 1.0
            cols[S] = (S * ns + np.arange(ns)).reshape(nth, nx, ny, 1, 1, 1, 1, 1)
            costs[S] = (1.0 - self.gamma) * self.terminal_value().astype(float)[..., None, None]
        indptr = np.arange(0, L * K + 1, K, dtype=np.int64)
        Pm = sp.csr_matrix((data.reshape(-1), cols.reshape(-1), indptr), shape=(L, self.n_states))
        Pm.eliminate_zeros()
        return SparseMDP(
            costs=costs.reshape(-1), P=Pm, n_states=self.n_states, n_controls=self.n_controls, gamma=self.gamma
        )


class _Arange(np.ndarray):
    """An index array that is ``arange(n)`` along one axis (made by :func:`open_grid`)."""


def open_grid(*sizes: int) -> tuple[np.ndarray, ...]:
    """``np.ix_`` of ``arange(size)`` for each size, marked so that :func:`pick` can use views."""
    return tuple(i.view(_Arange) for i in np.ix_(*map(np.arange, sizes)))


def pick(a: np.ndarray, *idx: np.ndarray) -> np.ndarray:
    """``a[idx]`` for index arrays that broadcast together; without copying when they come from
    :func:`open_grid` and cover ``a``'s axes in increasing output axes (the backup's layout)."""
    axes: list[int] = []
    for k, i in enumerate(idx):
        if not isinstance(i, _Arange) or i.size != a.shape[k]:
            return a[idx]
        wide = i.shape.index(i.size) if i.size > 1 else -1
        if wide < 0 or (axes and wide <= axes[-1]):
            return a[idx]
        axes.append(wide)
    shape = [1] * max(i.ndim for i in idx)
    for k, d in enumerate(axes):
        shape[d] = a.shape[k]
    return a.reshape(shape)


def next_mean(scenario: Scenario, k: int, e: np.ndarray, U: np.ndarray) -> np.ndarray:
    """Mean next error (heading wrapped) from a continuous error ``e`` ``(3,)`` at step ``k`` under
    controls ``U`` ``(m, 2)``: the ``m`` of the Bellman equation, off the grid."""
    r = scenario.reference_at(np.array([k, k + 1]))
    m = error_step(np.asarray(e, float)[None], U, r[0], r[1], scenario.dt)
    m[:, 2] = wrap_angle(m[:, 2])
    return m


def noise_kernels(scenario: Scenario, grid: GridSpec, cutoff: float = DEFAULT_NOISE_CUTOFF):
    """``(B_theta, B_x, B_y)`` of :meth:`dp.grid.Axis.noise_kernel` (``None``: noise-free axis)."""
    sx, sy, sth = scenario.noise.std
    return (
        grid.theta_axis.noise_kernel(sth, cutoff),
        grid.x_axis.noise_kernel(sx, cutoff),
        grid.y_axis.noise_kernel(sy, cutoff),
    )


def apply_kernels(kernels, V: np.ndarray) -> np.ndarray:
    """``(B_theta (x) B_x (x) B_y) V`` for one stage's values ``(n_th, n_x, n_y)``."""
    Bth, Bx, By = kernels
    W = V
    if By is not None:
        W = W @ By.T.astype(W.dtype)
    if Bx is not None:
        W = np.matmul(Bx.astype(W.dtype), W)
    if Bth is not None:
        W = (Bth.astype(W.dtype) @ W.reshape(W.shape[0], -1)).reshape(W.shape)
    return W


class PolicyEvaluator:
    """``V_t = c_pi(t) + gamma * P_pi(t) (B V_{t+1})`` for a fixed policy, one stage at a time."""

    def __init__(self, mdp: GridMDP, policy: np.ndarray):
        self.mdp = mdp
        self.idx, self.wts, self.cost = [], [], []  # per stage: no copy into one large block
        for t in range(mdp.n_stages):
            idx, wts, cost = mdp.policy_rows(t, policy[t])
            self.idx.append(idx.astype(np.int32))  # indices into one stage's states
            self.wts.append(wts.astype(mdp.dtype) * mdp.gamma)
            self.cost.append(cost.astype(mdp.dtype))

    def evaluate(self, t: int, V_next: np.ndarray) -> np.ndarray:
        W = self.mdp.blur(V_next).reshape(-1)
        v = self.cost[t] + np.einsum("ij,ij->i", W[self.idx[t]], self.wts[t])
        return v.reshape(self.mdp.stage_shape)
