"""The tracking problem as an MDP on the grid of :mod:`dp.grid`, with structured transitions.

States and stages
-----------------
A state is ``(t, e)``: a stage ``t`` and the error ``e = (e_x, e_y, e_theta)`` on the grid of
:mod:`dp.grid`.  How stages chain is the :class:`Horizon` (:func:`horizon_of` picks it):

- *periodic* (the reference repeats every ``P = period_steps`` steps and the run lasts at least
  one period): ``t = k mod P`` and stage ``t`` leads to ``t + 1 mod P``, a cycle of ``P`` stages;
  the discounted infinite-horizon problem (``gamma < 1``).
- *finite* (``period_steps = 0``, a run of ``N < P`` steps, or scheduled movers that do not repeat with
  the reference): ``t = k``, stages ``0..N`` with ``N`` the run's length, decisions at ``0..N-1`` and the
  terminal cost at ``N``.

Scheduled movers (:class:`mpc.agents.spec.Mover`) are part of the collision term stage by stage (their centres at
each stage's times, :mod:`dp.collision`); pedestrians are not: a policy solved in advance cannot know them.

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

Collisions.  ``F`` (:class:`dp.collision.CollisionTerm`) charges the transition for where it
leads: ``C_coll`` (``collision_penalty``, 100) if the mean next position is within the safety
margin, plus ``C_contact`` (``contact_penalty``, 3000) times the probability that the noisy
next position leaves the free space, both evaluated analytically at the stage's mean next
positions (no raster of the workspace; only the discs near the reference at that stage are
visited).  It is evaluated at the continuous mean, so an obstacle is as sharp on the coarse
outer nodes as near zero error.  The ``node`` model (the earlier one) charges grid states within
the margin; interpolation then spreads that penalty about one cell beyond the margin.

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

with ``W_theta[i_th, w]`` the heading-interpolated slab of ``W_{t+1}``.  Each ``M`` has two entries a
row, so the backup is one compiled kernel (:mod:`dp.kernels`) that applies them as two-point
stencils and reduces every slab into the running minimum over the controls at once; no
transition matrix and no ``Q`` block is ever stored.  ``backend="dense"`` keeps the form that
multiplies the dense ``M`` matrices (BLAS), the reference the kernel is tested against, and
:meth:`GridMDP.to_sparse` materialises the same rows as a scipy sparse matrix (for tests and for
QuantEcon) on small grids.

Stages in memory
----------------
What a stage's backup reads (:class:`StageData`: the interpolation cells and weights of its mean
next errors, the exit costs and ``F`` on its slabs, about 1 MB on the default grid) is computed
from the stage's two references when the stage is visited.  A finite horizon visits each stage
once, so nothing is kept: its memory is the solve's output (the value and the greedy control of
every stage) and one stage's arrays, whatever the number of stages.  The periodic problem sweeps
its cycle many times and keeps every stage's data (:meth:`GridMDP.prepare`) unless that would
exceed :data:`STAGE_CACHE_BYTES`, when it computes them again at each visit.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from mpc.cost import TrackingCost
from mpc.dynamics import error_step
from mpc.geometry import wrap_angle
from mpc.scenario import Scenario

from . import kernels
from .collision import CollisionTerm, mover_period
from .grid import GridError, GridSpec
from .size import STAGE_CACHE_BYTES, check_size
from .solvers import SparseMDP

DEFAULT_GAMMA = 0.99
DEFAULT_COLLISION_PENALTY = 100.0
DEFAULT_EXIT_PENALTY = 100.0  # per metre the mean lies outside the position grid
DEFAULT_NOISE_CUTOFF = 1e-2
DEFAULT_CONTACT_PENALTY = 3000.0  # expected cost of a step that leaves the free space
COLLISION_MODELS = ("next", "node")
BACKENDS = ("kernel", "dense")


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
    """Periodic if the reference repeats, the run lasts at least one period and every scheduled mover repeats with
    the reference (:func:`dp.collision.mover_period`), else the run's finite horizon."""
    P = mover_period(scenario)
    if P > 0 and scenario.steps >= P:
        return Horizon(P, periodic=True)
    return Horizon(scenario.steps, periodic=False)


def horizon_reason(scenario: Scenario) -> str:
    """Why the scenario's horizon is finite although its reference repeats (its movers), or ``""``."""
    P = int(getattr(scenario.reference, "period_steps", 0) or 0)
    if P and scenario.steps >= P and not mover_period(scenario):
        return f" (its scheduled movers do not repeat with the reference's period of {P} steps)"
    return ""


def check_model(scenario: Scenario, grid: GridSpec, options: ModelOptions, horizon: Horizon | None = None) -> Horizon:
    """Raise :class:`GridError` if this scenario, grid and options cannot make an MDP, or if its solve would not
    fit in this machine's memory (:func:`dp.size.check_size`, before anything is built); return its horizon."""
    horizon = horizon or horizon_of(scenario)
    if scenario.agents and options.collision_model != "next":
        raise GridError(
            f"collision_model={options.collision_model} does not see the scenario's scheduled movers; "
            "use collision_model=next"
        )
    if horizon.periodic and not options.gamma < 1.0:
        raise GridError(f"gamma must be < 1 for the periodic (infinite-horizon) problem, got {options.gamma:g}")
    check_size(scenario, grid, horizon)
    return horizon


@dataclass
class StageCosts:
    """The stage-independent parts of ``c(t, e, u)`` and of ``V(N, .)``."""

    state: np.ndarray  # (n_th, n_x, n_y)  l(e, 0)
    control: np.ndarray  # (n_v, n_w)        l(0, u)
    terminal: np.ndarray  # (n_th, n_x, n_y)  l_T(e)


@dataclass
class StageData:
    """What stage ``t``'s backup reads: the cells ``lo`` and weights ``f`` of its mean next errors on each axis
    (heading ``(n_th, n_w)``, position ``(n_th, n_v, n_x)`` / ``(n_th, n_v, n_y)``), the exit costs, ``F`` on its
    slabs and the node model's penalty."""

    th_lo: np.ndarray  # (n_th, n_w) int32
    th_f: np.ndarray  # (n_th, n_w) in the model's dtype
    x_lo: np.ndarray  # (n_th, n_v, n_x) int32
    x_f: np.ndarray  # (n_th, n_v, n_x) float64
    y_lo: np.ndarray  # (n_th, n_v, n_y) int32
    y_f: np.ndarray  # (n_th, n_v, n_y) float64
    exit_x: np.ndarray  # (n_th, n_v, n_x) float64: C_exit * excess of m_x
    exit_y: np.ndarray  # (n_th, n_v, n_y) float64
    coll: np.ndarray | None  # (n_th, n_v, n_x, n_y) float32: F at m_xy + r_{t+1} ("next" model)
    node: np.ndarray | None  # (n_x, n_y) float64: C_coll [clearance(p~ + r_t) < margin] ("node" model)

    @property
    def nbytes(self) -> int:
        return sum(a.nbytes for a in vars(self).values() if isinstance(a, np.ndarray))


_EMPTY = np.zeros((0, 0, 0, 0), dtype=np.float32)


class GridMDP:
    """The discretised tracking MDP of one scenario, grid, :class:`ModelOptions` and :class:`Horizon`.

    Solver interface (see :mod:`dp.solvers`): ``n_stages``, ``cyclic``, ``stage_shape``, ``gamma``,
    ``next_stage(t)``, ``backup(t, V_next)``, ``evaluator(policy)``, ``initial_value()``.
    Value arrays are ``(n_values, n_theta, n_x, n_y)`` (``n_values`` = ``P``, or ``N + 1`` with the
    terminal stage); a policy is ``(n_stages, n_theta, n_x, n_y)`` control indices (``w`` fastest).

    Parameters
    ----------
    scenario, grid, options, horizon
        The problem, its grids, the penalties and discount, and the horizon (default :func:`horizon_of`).
    dtype
        The values' floating type (float32 by default; float64 for tests against exact answers).
    backend
        ``"kernel"`` (the compiled stencil kernels of :mod:`dp.kernels`) or ``"dense"`` (the dense
        interpolation matrices with BLAS: the reference).
    threads
        Threads a stage's backup is split over (None: :func:`dp.kernels.default_threads`).
    """

    def __init__(
        self,
        scenario: Scenario,
        grid: GridSpec,
        options: ModelOptions | None = None,
        dtype=np.float32,
        horizon: Horizon | None = None,
        backend: str = "kernel",
        threads: int | None = None,
    ):
        t0 = time.perf_counter()
        if backend not in BACKENDS:
            raise GridError(f"backend must be one of {', '.join(BACKENDS)}, got {backend!r}")
        self.scenario, self.grid, self.backend = scenario, grid, backend
        self.options = options or ModelOptions()
        self.horizon = check_model(scenario, grid, self.options, horizon)
        self.cyclic = self.horizon.periodic
        self.gamma = self.options.gamma
        self.dtype = np.dtype(dtype)
        self.n_stages = self.horizon.stages
        self.n_values = self.horizon.n_values
        self.cost = TrackingCost.from_weights(scenario.cost)
        ax_th, ax_x, ax_y = grid.theta_axis, grid.x_axis, grid.y_axis
        self.axes = (ax_th, ax_x, ax_y)
        self.stage_shape: tuple[int, ...] = grid.stage_shape
        self.controls = grid.controls(scenario)
        self.n_controls = grid.n_v * grid.n_w
        self.refs = scenario.reference_at(np.arange(self.n_stages + 1))  # r_0..r_S (periodic: r_P = r_0)
        th, xs, ys = ax_th.nodes, ax_x.nodes, ax_y.nodes
        Eg = np.zeros(self.stage_shape + (3,))
        Eg[..., 0] = xs[None, :, None]
        Eg[..., 1] = ys[None, None, :]
        Eg[..., 2] = th[:, None, None]
        self.costs = StageCosts(
            state=self.cost.stage(Eg, np.zeros(2)),
            control=self.cost.stage(np.zeros(3), self.controls).reshape(grid.n_v, grid.n_w),
            terminal=self.cost.terminal(Eg),
        )
        self._state32 = self.costs.state.astype(self.dtype)
        self._pos = np.stack(np.meshgrid(xs, ys, indexing="ij"), axis=-1)  # (n_x, n_y, 2)
        self.collision = (
            CollisionTerm(scenario, self.options.collision_penalty, self.options.contact_penalty)
            if self.options.collision_model == "next"
            else None
        )
        self.kernels = noise_kernels(scenario, grid, self.options.noise_cutoff)
        self.threads = kernels.StageThreads(threads)
        self._stages: list[StageData] | None = None
        self._last: tuple[int, StageData] | None = None
        self.build_s = time.perf_counter() - t0

    # ------------------------------------------------------------------ sizes
    @property
    def n_states(self) -> int:
        """Grid states of every value stage (the terminal one included)."""
        return self.n_values * int(np.prod(self.stage_shape))

    def next_stage(self, t: int) -> int:
        return (t + 1) % self.n_stages if self.cyclic else t + 1

    # ------------------------------------------------------------------ the stages
    def stage(self, t: int) -> StageData:
        """Stage ``t``'s :class:`StageData` (kept for every stage after :meth:`prepare`, else computed now)."""
        if self._stages is not None:
            return self._stages[t]
        if self._last is not None and self._last[0] == t:
            return self._last[1]
        data = self._stage_data(t)
        self._last = (t, data)
        return data

    def _stage_data(self, t: int) -> StageData:
        ax_th, ax_x, ax_y = self.axes
        th = ax_th.nodes
        nv, nw = self.grid.n_v, self.grid.n_w
        E = np.zeros((th.size, 1, 1, 3))
        E[..., 2] = th[:, None, None]
        m = error_step(E, self.controls.reshape(1, nv, nw, 2), self.refs[t], self.refs[t + 1], self.scenario.dt)
        dxy = m[:, :, 0, :2]  # (n_th, n_v, 2): independent of w
        mth = wrap_angle(m[:, 0, :, 2])  # (n_th, n_w):  independent of v
        if not (np.allclose(m[..., :2], dxy[:, :, None, :]) and np.allclose(wrap_angle(m[..., 2] - mth[:, None]), 0)):
            raise GridError(
                "the error dynamics do not have the assumed structure (displacement in "
                "(t, e_theta, v), heading in (t, e_theta, w))"
            )
        th_lo, _, th_f = ax_th.locate(mth)
        mx = ax_x.nodes[None, None, :] + dxy[..., 0, None]  # (n_th, n_v, n_x)
        my = ax_y.nodes[None, None, :] + dxy[..., 1, None]
        x_lo, _, x_f = ax_x.locate(mx)
        y_lo, _, y_f = ax_y.locate(my)
        ce = self.options.exit_penalty
        coll = node = None
        if self.collision is not None:
            coll = self.collision.stage(ax_x.nodes, ax_y.nodes, dxy + self.refs[t + 1, :2])
            if self.collision.n_movers:  # the end against the movers at t+1, the midpoint at t+1/2
                mid = 0.5 * (dxy + self.refs[t, :2] + self.refs[t + 1, :2])
                self.collision.mover_stage(t, ax_x.nodes, ax_y.nodes, dxy + self.refs[t + 1, :2], mid, coll)
        else:
            clear = self.scenario.clearance(self._pos + self.refs[t, :2])
            node = np.where(clear < self.scenario.safety_margin, self.options.collision_penalty, 0.0)
        i32 = np.int32
        return StageData(
            th_lo.astype(i32), th_f.astype(self.dtype), x_lo.astype(i32), x_f, y_lo.astype(i32), y_f,
            ce * ax_x.excess(mx), ce * ax_y.excess(my), coll, node,
        )  # fmt: skip

    def prepare(self) -> GridMDP:
        """Compute and keep every stage's data now, where the stages cycle (the periodic problem sweeps them
        many times) and they fit in :data:`STAGE_CACHE_BYTES`; a finite horizon computes each at its visit."""
        if self.cyclic and self._stages is None:
            first = self._stage_data(0)
            if first.nbytes * self.n_stages <= STAGE_CACHE_BYTES:
                self._stages = [first] + [self._stage_data(t) for t in range(1, self.n_stages)]
        return self

    def node_collision(self, t: int) -> np.ndarray:
        """The ``node`` model's ``K(t, .)`` ``(n_x, n_y)`` (zeros with the ``next`` model)."""
        if self.collision is not None:
            return np.zeros(self.stage_shape[1:])
        if t == self.n_stages and not self.cyclic:  # the terminal stage has no StageData
            clear = self.scenario.clearance(self._pos + self.refs[t, :2])
            return np.where(clear < self.scenario.safety_margin, self.options.collision_penalty, 0.0)
        node = self.stage(t).node
        assert node is not None
        return node

    def next_collision(self, t: int) -> np.ndarray | None:
        """``F`` of stage ``t`` (:mod:`dp.collision`) at every node and speed, ``(n_th, n_v, n_x, n_y)`` float32;
        ``None`` with the ``node`` model."""
        return self.stage(t).coll

    def terminal_value(self) -> np.ndarray:
        """``V(N, .) = l_T + K(N, .)`` of a finite horizon, ``(n_th, n_x, n_y)``."""
        return (self.costs.terminal + self.node_collision(self.n_stages)[None]).astype(self.dtype)

    def initial_value(self) -> np.ndarray:
        """Periodic: every stage's cheapest immediate cost, as if repeated forever (a starting guess).
        Finite: zeros, with the terminal value at stage ``N`` (one backward sweep makes it exact)."""
        V = np.zeros((self.n_values,) + self.stage_shape, dtype=self.dtype)
        if not self.cyclic:
            V[-1] = self.terminal_value()
            return V
        base = self.costs.state + self.costs.control.min()
        for t in range(self.n_stages):  # one stage at a time
            V[t] = (base + self.node_collision(t)[None]) / (1.0 - self.gamma)
        return V

    # ------------------------------------------------------------------ operators
    def blur(self, V_next: np.ndarray) -> np.ndarray:
        """``W = B V`` for one stage ``(n_th, n_x, n_y)`` (the noise on the nodes)."""
        return apply_kernels(self.kernels, V_next)

    def stage_const(self, t: int) -> np.ndarray:
        """The control-independent part of ``c``: ``l(e, 0) + K(t, .)``, ``(n_th, n_x, n_y)`` in the model's dtype."""
        if self.collision is not None:
            return self._state32
        return (self.costs.state + self.node_collision(t)[None]).astype(self.dtype)

    def weights(self, s: StageData, gamma: float) -> tuple[np.ndarray, ...]:
        """``(gamma (1 - f_x), gamma f_x, 1 - f_y, f_y)`` of stage data ``s`` in the model's dtype (the entries of
        the dense ``gamma M_x`` and ``M_y``)."""
        dt = self.dtype
        return (
            (gamma * (1.0 - s.x_f)).astype(dt), (gamma * s.x_f).astype(dt), (1.0 - s.y_f).astype(dt),
            s.y_f.astype(dt),
        )  # fmt: skip

    def backup(self, t: int, V_next: np.ndarray, out: tuple[np.ndarray, np.ndarray] | None = None):
        """Bellman backup of stage ``t``: ``(V_t, greedy control index)``, each ``(n_th, n_x, n_y)`` (into ``out``
        where given: a value array of the model's dtype and an integer array)."""
        if self.backend == "dense":
            return dense_backup(self, t, V_next, out)
        nth = self.stage_shape[0]
        s = self.stage(t)
        W = np.ascontiguousarray(self.blur(np.asarray(V_next, dtype=self.dtype)), dtype=self.dtype)
        val, pol = out if out is not None else (np.empty(self.stage_shape, self.dtype), np.empty(self.stage_shape, int))
        a0, a1, b0, b1 = self.weights(s, self.gamma)
        self.threads.run(
            kernels.backup, nth, W, s.th_lo, s.th_f, s.x_lo, a0, a1, s.y_lo, b0, b1, self.costs.control, s.exit_x,
            s.exit_y.astype(self.dtype), _EMPTY if s.coll is None else s.coll, self.stage_const(t), val, pol,
        )  # fmt: skip
        return val, pol

    def evaluator(self, policy: np.ndarray) -> PolicyEvaluator:
        return PolicyEvaluator(self, policy)

    def to_sparse(self, max_nnz: float = 5e8) -> SparseMDP:
        """The same MDP as explicit state-action rows (:func:`dp.sparse.to_sparse`; small grids)."""
        from .sparse import to_sparse

        return to_sparse(self, max_nnz)

    # ------------------------------------------------------------------ the dense reference
    def interpolation(self, t: int) -> tuple[np.ndarray, np.ndarray]:
        """Dense 1-D interpolation matrices of stage ``t``: ``gamma M_x`` ``(n_th, n_v, x_out, x_in)`` and ``M_y'``
        ``(n_th, n_v, y_in, y_out)`` (two entries a row: the weights of :meth:`weights`)."""
        nth, nx, ny = self.stage_shape
        s = self.stage(t)
        a0, a1, b0, b1 = self.weights(s, self.gamma)
        Mx = np.zeros((nth, self.grid.n_v, nx, nx), dtype=self.dtype)
        i, v, o = np.ogrid[:nth, : self.grid.n_v, :nx]
        Mx[i, v, o, s.x_lo] = a0
        Mx[i, v, o, s.x_lo + 1] += a1
        MyT = np.zeros((nth, self.grid.n_v, ny, ny), dtype=self.dtype)
        i, v, o = np.ogrid[:nth, : self.grid.n_v, :ny]
        MyT[i, v, s.y_lo, o] = b0
        MyT[i, v, s.y_lo + 1, o] += b1
        return Mx, MyT

    def expected_next(self, t: int, V_next: np.ndarray) -> np.ndarray:
        """``gamma I[B V_{t+1}](m(t, e, u))`` for every node and control of stage ``t``, laid out
        ``(n_th, n_v, n_x, n_w, n_y)``, by dense products (the reference for the kernels; a new array)."""
        nth, nx, ny = self.stage_shape
        nv, nw = self.grid.n_v, self.grid.n_w
        s = self.stage(t)
        W = self.blur(np.asarray(V_next, dtype=self.dtype))
        f = s.th_f[..., None, None]  # (n_th, n_w, 1, 1)
        Wth = W[s.th_lo]
        Wth += f * (W[(s.th_lo + 1) % nth] - Wth)  # (n_th, n_w, n_x, n_y)
        Mx, MyT = self.interpolation(t)
        A = np.matmul(Mx.reshape(nth, nv * nx, nx), Wth.transpose(0, 2, 1, 3).reshape(nth, nx, nw * ny))
        return np.matmul(A.reshape(nth, nv, nx * nw, ny), MyT).reshape(nth, nv, nx, nw, ny)

    def q_values(self, t: int, V_next: np.ndarray) -> np.ndarray:
        """``Q[i_th, v, x, w, y]`` of stage ``t`` without :meth:`stage_const` (dense, a new array)."""
        s = self.stage(t)
        A = self.expected_next(t, V_next)
        A += (self.costs.control[None, :, None, :, None] + s.exit_x[..., None, None]).astype(self.dtype)
        rest = s.exit_y.astype(self.dtype)[:, :, None, None, :]
        if s.coll is not None:
            rest = rest + s.coll[:, :, :, None, :].astype(self.dtype)
        A += rest
        return A


def dense_backup(mdp: GridMDP, t: int, V_next: np.ndarray, out=None) -> tuple[np.ndarray, np.ndarray]:
    """:meth:`GridMDP.backup` by the dense products of :meth:`GridMDP.q_values` (the reference backend)."""
    nth, nx, ny = mdp.stage_shape
    A = mdp.q_values(t, V_next)  # (th, v, x, w, y)
    Q = np.ascontiguousarray(A.transpose(0, 2, 4, 1, 3)).reshape(nth, nx, ny, mdp.n_controls)
    pol = Q.argmin(axis=-1)
    val = np.take_along_axis(Q, pol[..., None], axis=-1)[..., 0] + mdp.stage_const(t)
    if out is None:
        return val, pol
    out[0][...], out[1][...] = val, pol
    return out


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


def next_mean(scenario: Scenario, k: int, e: np.ndarray, U: np.ndarray) -> np.ndarray:
    """Mean next error (heading wrapped) from a continuous error ``e`` ``(3,)`` at step ``k`` under
    controls ``U`` ``(m, 2)``: the ``m`` of the Bellman equation, off the grid."""
    r = scenario.reference_at(np.array([k, k + 1]))
    m = error_step(np.asarray(e, float)[None], U, r[0], r[1], scenario.dt)
    m[:, 2] = wrap_angle(m[:, 2])
    return m


class PolicyEvaluator:
    """``V_t = c_pi(t) + gamma * P_pi(t) (B V_{t+1})`` for a fixed policy, one stage at a time (a compiled kernel
    over the policy's one control a node: :func:`dp.kernels.evaluate_policy`)."""

    def __init__(self, mdp: GridMDP, policy: np.ndarray):
        self.mdp = mdp
        self.policy = np.asarray(policy)
        self._v, self._w = (a.astype(np.uint16) for a in np.divmod(self.policy, mdp.grid.n_w))

    def evaluate(self, t: int, V_next: np.ndarray) -> np.ndarray:
        m = self.mdp
        s = m.stage(t)
        W = np.ascontiguousarray(m.blur(np.asarray(V_next, dtype=m.dtype)), dtype=m.dtype)
        out = np.empty(m.stage_shape, dtype=m.dtype)
        m.threads.run(
            kernels.evaluate_policy, m.stage_shape[0], W, self._v[t], self._w[t], s.th_lo, s.th_f, s.x_lo,
            s.x_f, s.y_lo, s.y_f, m.gamma, m.costs.control, s.exit_x, s.exit_y,
            _EMPTY if s.coll is None else s.coll, m.stage_const(t), out,
        )  # fmt: skip
        return out
