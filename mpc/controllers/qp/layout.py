"""The convex CEC's QP: its fixed sparsity pattern, the per-step fill of its values, its merit function.

Variables, in three blocks ``z = (E, U, S)``: errors ``E = (e_0..e_T)``, controls
``U = (u_0..u_{T-1})`` and slacks ``S = (s_1..s_T)`` (one per obstacle row plus one for the
box, per step, as in :mod:`mpc.controllers.nlp`, and one per moving agents' row where there
are any).  The QP, in OSQP's form::

    min  1/2 z' P z + q' z     s.t.  l <= A z <= u

is the tracking problem linearised around a nominal plan ``(E^, U^)``:

* dynamics, first order (``A_t, B_t`` from :func:`mpc.dynamics.unicycle_jacobians` at
  ``x^_t = e^_t + r_t``)::

      e_0 = e(x_k)
      e_{t+1} - A_t e_t - B_t u_t = f(e^_t + r_t, u^_t) - r_{t+1} - A_t e^_t - B_t u^_t

* cost, Gauss-Newton: with the residuals ``rho`` of :class:`mpc.cost.TrackingCost`
  (``l = ||rho||^2``) and their Jacobians ``J`` at the nominal,
  ``l(z) ~ ||rho^ + J (z - z^)||^2``, i.e. ``P = 2 gamma^t J'J`` and
  ``q = 2 gamma^t J'(rho^ - J z^)`` stage by stage, the terminal stage alike.  The heading
  residual ``sqrt(q) (1 - cos e_theta)`` has Jacobian ``sqrt(q) sin e_theta``, which
  vanishes at zero error, so a proximal term ``heading_reg (e_theta,t - e^_theta,t)^2``
  (``P += 2 heading_reg``, ``q -= 2 heading_reg e^_theta``) makes ``P`` positive definite
  in the headings.  It is zero at a fixed point: converged SQP solves the NLP itself.
* obstacles: disc ``i`` (radius plus ``safety_margin``) becomes the half-space tangent to
  it at the nominal position's projection onto its circle
  (:func:`mpc.geometry.tangent_halfspaces`)::

      a_{t,i} . (p~_t + r_t) + s_{t,i} >= a_{t,i} . c_i + R_i            t = 1..T

  the linearisation of ``||p - c_i|| >= R_i`` at the nominal point; every point of the
  half-space is outside the disc.  With more discs than ``disc_slots`` each stage has
  ``disc_slots`` such rows, for the discs nearest its nominal point (the smallest
  ``||p^_t - c_i|| - R_i``, :func:`mpc.geometry.nearest_slots`), chosen at each linearisation.
* moving agents (:mod:`mpc.controllers.agents`, where the scenario has them): per stage
  ``agent_slots`` half-spaces tangent to the slots' kept-out discs (centre ``c_tj``, radius
  ``R_tj`` at stage ``t``) at the nominal point, and per step as many at the nominal segment's
  midpoint against the agents at the half step::

      a_tj . (p~_t + r_t) + sigma_tj >= a_tj . c_tj + R_tj                         t = 1..T
      a'_tj . ((p~_t + p~_{t+1}) + (r_t + r_{t+1})) / 2 + sigma'_tj >= a'_tj . c'_tj + R'_tj   t = 0..T-1

  (:func:`mpc.geometry.stage_halfspaces`), each row softened by a slack of its own at
  ``agent_penalty`` per metre (below ``slack_penalty``: static discs stay harder); a slot with
  no agent has its row inactive (normal 0, lower bound ``-inf``): the same pattern every step.
* the workspace shrunk by the margin, one slack per step for its four faces; control
  bounds; ``S >= 0``; ``slack_penalty * sum S`` in the cost (an exact L1 penalty: the QP
  is always feasible).
* chance constraints (when :attr:`LinearisedQP.chance` is set, :mod:`mpc.controllers.chance`):
  the obstacle rows' lower bounds gain the stage's disc margins and the box faces move in by
  its axis margins, the margins computed at the step's first linearisation and kept for the
  step; the pattern is unchanged.
* stopped stages: at ``v^_t = 0`` the position does not depend on the heading to first
  order, so a QP around a stopped plan cannot plan "turn, then drive" and the stopped plan
  is a fixed point of Gauss-Newton SQP.  Stages with ``v^_t < v_floor`` get the heading
  column of ``A_t`` at ``v = v_floor`` (the dynamics' values stay exact) and the gradient
  the adjoint correction ``q += (A_exact - A_model)' y^`` (``y^``: the dual estimate, OSQP's
  convention ``P z + q + A' y = 0``), so the QP's KKT conditions at the nominal are the
  NLP's.
* terminal value (``terminal_value``, :mod:`mpc.controllers.terminal`): the terminal stage's
  ``H`` and ``g`` become ``gamma^T`` times the convex quadratic model of ``V`` at the nominal
  ``e^_T`` (its gradient and PSD-projected Hessian, at stage ``terminal_stage``) plus the
  heading proximal term, in a full 3x3 pattern; the merit takes ``V`` in place of ``l_T``.

Rows of ``A``, in order: ``e_0`` and the dynamics (``3 (T+1)``, equalities), the
half-spaces (``T n_rows``, ``n_rows = min(n_obs, disc_slots)``), the box faces (``4 T``), the control
bounds (``2 T``), ``S >= 0``, then the agents' stage rows and midpoint rows (``T agent_slots`` each).
Without agents, and with no more discs than ``disc_slots``, the QP is exactly the one without either.

``P`` (upper triangle) and ``A`` are CSC matrices whose pattern is fixed when the layout is
built; a step rewrites their ``data`` (``Px``, ``Ax``) and ``q, l, u`` in place through index
arrays computed once (:class:`BlockScatter`), so a solver set up once only needs its values
updated.

The merit of a plan (SQP line search, :meth:`LinearisedQP.merit`) is the L1 exact-penalty
function of the nonlinear problem::

    phi(z) = plan cost + nu * (distance and box violations) + mu * ||dynamics defects||_1
             + nu_a * (agent violations)
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from ...cost import TrackingCost
from ...dynamics import error_step, unicycle_jacobians
from ...geometry import box_distance, disc_distances, nearest_slots, stage_halfspaces, tangent_halfspaces
from ...scenario import Scenario
from ..agents import AgentStages
from ..chance import ChanceModel, StageMargins
from ..terminal import TerminalValue
from ..warmstart import shift_plan

INF = 1e30  # OSQP's infinity
#: obstacle half-spaces ``(a (T, n_obs, 2), b (T, n_obs))`` at nominal positions ``(T, 2)``
HalfSpaces = Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]]


def structural_mask(blocks: np.ndarray) -> np.ndarray:
    """Entries of a batch of matrices that are non-zero anywhere in the batch."""
    return np.any(blocks != 0.0, axis=0)


class SparsityPattern:
    """COO triplets collected while laying out a matrix, then mapped into its CSC ``data``."""

    def __init__(self, shape: tuple[int, int]):
        self.shape = shape
        self.rows: list[np.ndarray] = []
        self.cols: list[np.ndarray] = []
        self.vals: list[np.ndarray] = []
        self.count = 0

    def add(self, rows: np.ndarray | int, cols: np.ndarray | int, vals: np.ndarray | float = 0.0) -> np.ndarray:
        """Add entries (broadcast together); returns their COO ids, same shape."""
        r, c, v = np.broadcast_arrays(np.asarray(rows), np.asarray(cols), np.asarray(vals, float))
        ids = self.count + np.arange(r.size).reshape(r.shape)
        self.count += r.size
        self.rows.append(r.ravel())
        self.cols.append(c.ravel())
        self.vals.append(v.ravel())
        return ids

    def build(self) -> tuple[sp.csc_matrix, np.ndarray]:
        """The CSC matrix and ``slot``: ``slot[id]`` is where COO entry ``id`` sits in ``data``."""
        rows, cols = np.concatenate(self.rows), np.concatenate(self.cols)
        ids = np.arange(self.count, dtype=float) + 1.0  # +1: an id of 0 must not vanish
        M = sp.csc_matrix((ids, (rows, cols)), shape=self.shape)
        M.sort_indices()
        if M.nnz != self.count:
            raise ValueError("QP pattern has duplicate entries")
        slot = np.empty(self.count, dtype=np.intp)
        slot[M.data.astype(np.intp) - 1] = np.arange(M.nnz)
        M.data[:] = np.concatenate(self.vals)[M.data.astype(np.intp) - 1]
        return M, slot


@dataclass(frozen=True)
class BlockScatter:
    """Where the structural entries of a batch of dense blocks go in a sparse matrix:
    ``data[slots] = blocks.take(index)`` (``index``: flat positions in the batch)."""

    slots: np.ndarray
    index: np.ndarray


class ReferenceWindow:
    """A reference window ``r_0..r_T`` (heading unwrapped) and what the QP derives from it alone."""

    __slots__ = ("box_l", "box_u", "directions", "mid_xy", "next", "next_xy", "next_xy_col", "now", "ref")

    def __init__(self, ref: np.ndarray, box_lo: np.ndarray, box_hi: np.ndarray):
        ref = np.array(ref, dtype=float)
        ref.setflags(write=False)
        self.ref, self.now, self.next = ref, ref[:-1], ref[1:]
        self.next_xy = np.ascontiguousarray(ref[1:, :2])
        self.next_xy_col = self.next_xy[:, :, None]
        # where a nominal point sits at an obstacle centre, its half-space faces along the reference
        self.directions = np.column_stack([np.cos(ref[1:, 2]), np.sin(ref[1:, 2])])
        self.mid_xy = 0.5 * (ref[:-1, :2] + ref[1:, :2])  # the steps' midpoints, for the agents' midpoint rows
        T = len(ref) - 1
        box_l = np.empty((T, 4))
        box_u = np.empty((T, 4))
        box_l[:, [1, 3]] = -INF
        box_u[:, [0, 2]] = INF
        box_l[:, 0] = box_lo[0] - ref[1:, 0]
        box_u[:, 1] = box_hi[0] - ref[1:, 0]
        box_l[:, 2] = box_lo[1] - ref[1:, 1]
        box_u[:, 3] = box_hi[1] - ref[1:, 1]
        self.box_l, self.box_u = box_l.ravel(), box_u.ravel()


@dataclass(frozen=True, slots=True)
class Linearisation:
    """The nominal point the QP was last linearised at (what a backend that builds its own model needs)."""

    e0: np.ndarray
    window: ReferenceWindow
    E: np.ndarray  # (T+1, 3), its last state extended when asked
    U: np.ndarray  # (T, 2)
    y: np.ndarray | None  # the dual estimate, OSQP's convention (stopped-stage correction)
    obstacles: bool  # False: the obstacle rows are left out (a cold start's first phase)
    margins: StageMargins | None = None  # chance constraints: the step's margins beyond the floor
    agents: AgentStages | None = None  # the moving agents' slots of the step (None: their rows inactive)


class LinearisedQP:
    """The QP's fixed sparsity pattern and the per-step fill of its values (see the module docstring).

    ``P`` (upper triangle), ``A`` (CSC) and ``q, l, u`` live in preallocated
    arrays (``Px``, ``Ax``, ``q``, ``l``, ``u``) that :meth:`linearise` rewrites in place.
    """

    def __init__(
        self,
        scenario: Scenario,
        T: int,
        *,
        slack_penalty: float = 1e4,
        heading_reg: float = 1e-3,
        v_floor: float = 0.05,
        terminal_value: TerminalValue | None = None,
        disc_slots: int = 0,
        agent_slots: int = 0,
        agent_stages: int = 0,
        agent_midpoints: bool = True,
        agent_penalty: float = 1e3,
    ):
        """``disc_slots``: half-space rows per stage for the static discs where there are more discs (0: one per
        disc); ``agent_slots``: rows per stage for the moving agents (0: none, as without agents) at the first
        ``agent_stages`` stages (0: all), with ``agent_midpoints`` as many per step at its midpoint, each softened
        by a slack of its own at ``agent_penalty`` per metre."""
        self.scenario, self.T = scenario, T
        # with a terminal value, the terminal block is V's convex quadratic model at the nominal e_T,
        # at stage terminal_stage (the controller sets it each step)
        self.terminal_value, self.terminal_stage = terminal_value, 0
        self.cost = TrackingCost.from_weights(scenario.cost)
        self.dt = scenario.dt
        self.slack_penalty = float(slack_penalty)
        self.heading_reg = float(heading_reg)
        self.v_floor = float(v_floor)
        if self.v_floor < 0:
            raise ValueError("v_floor must be >= 0")
        if self.heading_reg <= 0:
            raise ValueError("heading_reg must be > 0 (it makes P positive definite in the headings)")
        self.n_obs = len(scenario.obstacles)
        #: half-space rows per stage for the static discs, and whether they are fewer than the discs
        self.n_rows = n_rows = min(self.n_obs, disc_slots) if disc_slots else self.n_obs
        self.slotted = n_rows < self.n_obs
        self.disc_index: np.ndarray | None = None  # slotted: each stage's rows' discs (T, n_rows), per linearisation
        #: the moving agents' slots per stage (and per step's midpoint), the stages that have them, their slacks'
        #: penalty per metre
        self.n_agents = K = int(agent_slots)
        self.agent_stages = min(int(agent_stages) or T, T) if K else 0
        self.agent_midpoints = bool(agent_midpoints) and K > 0
        self.agent_penalty = float(agent_penalty)
        self.n_agent_rows = K * (2 if self.agent_midpoints else 1)  # per agent stage, one slack each
        #: this control step's agent slots (the controller sets it; None: the agents' rows inactive)
        self.agents: AgentStages | None = None
        self.n_slack = ns = n_rows + 1
        self.centers = scenario.obstacle_centers
        self.radii = scenario.obstacle_radii + scenario.safety_margin
        self.nE, self.nU, self.nS = nE, nU, nS = 3 * (T + 1), 2 * T, ns * T
        self.nA = nA = self.agent_stages * self.n_agent_rows  # the agents' slacks
        self.n = n = nE + nU + nS + nA
        self.slices = {
            "E": slice(0, nE),
            "U": slice(nE, nE + nU),
            "S": slice(nE + nU, nE + nU + nS),
            "A": slice(nE + nU + nS, n),
        }
        # the variables' indices by stage
        iE = np.arange(nE).reshape(T + 1, 3)
        iU = nE + np.arange(nU).reshape(T, 2)
        iS = nE + nU + np.arange(nS).reshape(T, ns)
        iA = nE + nU + nS + np.arange(nA).reshape(self.agent_stages, self.n_agent_rows)
        rows = self._build_constraints(iE, iU, iS, iA)
        self._build_hessian(iE, iU)
        self._build_vectors()
        self._build_views()
        # warm starts: the variables and rows of stage t + 1 become those of stage t (the last keeps its own)
        shifted = [shift_plan(iE), shift_plan(iU), shift_plan(iS), *([shift_plan(iA)] if nA else [])]
        self.shift_x = np.concatenate([i.ravel() for i in shifted])
        self.shift_y = np.concatenate([shift_plan(r).ravel() for r in rows])

    def _structure(self) -> dict[str, np.ndarray]:
        """The structural non-zeros of the blocks that change, from the shared Jacobians at random points:
        ``A_t`` (3 x 3) and ``B_t`` (3 x 2) as row and column indices, the stage Hessian of ``(e_t, u_t)`` and
        the terminal one of ``e_T`` as the rows and columns of their upper triangles."""
        rng = np.random.default_rng(0)
        xs, us = rng.normal(size=(8, 3)), rng.uniform(0.1, 1.0, size=(8, 2))
        Aj, Bj = unicycle_jacobians(xs, us, self.dt)
        Js = self.cost.stage_residual_jacobian(rng.normal(size=(8, 3)))
        Jt = self.cost.terminal_residual_jacobian(rng.normal(size=(8, 3)))
        HS = structural_mask(np.einsum("bki,bkj->bij", Js, Js)) | np.eye(5, dtype=bool)
        HT = structural_mask(np.einsum("bki,bkj->bij", Jt, Jt)) | np.eye(3, dtype=bool)
        if self.terminal_value is not None:  # V's Hessian model is dense in (e_x, e_y, e_theta)
            HT = np.ones((3, 3), dtype=bool)
        found = {}
        found["A_rows"], found["A_cols"] = np.nonzero(structural_mask(Aj))
        found["B_rows"], found["B_cols"] = np.nonzero(structural_mask(Bj))
        found["hs_rows"], found["hs_cols"] = np.nonzero(np.triu(HS))
        found["ht_rows"], found["ht_cols"] = np.nonzero(np.triu(HT))
        return found

    def _build_constraints(
        self, iE: np.ndarray, iU: np.ndarray, iS: np.ndarray, iA: np.ndarray
    ) -> tuple[np.ndarray, ...]:
        """``A``'s pattern (rows: ``e_0 = e0`` then the dynamics, obstacles, box, u bounds, ``s >= 0``, the agents'
        slacks ``>= 0``, the agents' rows) and the scatters of the values a step rewrites; returns each row group's
        indices by stage."""
        T, n_obs, ns, nE = self.T, self.n_rows, self.n_slack, self.nE
        s = self._structure()
        self._pattern = s
        self.r_obs = nE
        self.r_box = self.r_obs + T * n_obs
        self.r_u = self.r_box + 4 * T
        self.r_s = self.r_u + self.nU
        self.r_agents = self.r_s + self.nS + self.nA  # after the slacks' bounds, the agents' own
        K, Ra = self.n_agents, self.agent_stages
        self.m = self.r_agents + self.nA
        A = SparsityPattern((self.m, self.n))
        dyn_rows = np.arange(nE).reshape(T + 1, 3)
        A.add(dyn_rows, iE, 1.0)  # e_{t+1} (and e_0)
        ids_A = A.add(dyn_rows[1:][:, s["A_rows"]], iE[:-1][:, s["A_cols"]])  # -A_t e_t
        ids_B = A.add(dyn_rows[1:][:, s["B_rows"]], iU[:, s["B_cols"]])  # -B_t u_t
        obs_rows = self.r_obs + np.arange(T * n_obs).reshape(T, n_obs)
        ids_normals = A.add(obs_rows[:, :, None], iE[1:, None, :2])  # a . p~_{t+1}
        A.add(obs_rows, iS[:, :n_obs], 1.0)  # + s_{t,i}
        box_rows = self.r_box + np.arange(4 * T).reshape(T, 4)
        A.add(box_rows, iE[1:][:, [0, 0, 1, 1]], 1.0)
        A.add(box_rows, iS[:, n_obs : n_obs + 1], np.array([1.0, -1.0, 1.0, -1.0]))
        u_rows = self.r_u + np.arange(self.nU).reshape(T, 2)
        A.add(u_rows.ravel(), iU.ravel(), 1.0)
        s_rows = self.r_s + np.arange(self.nS).reshape(T, ns)
        A.add(s_rows.ravel(), iS.ravel(), 1.0)
        groups = [dyn_rows, obs_rows, box_rows, u_rows, s_rows]
        ids_agents = []
        if K:  # sigma >= 0; stage rows a . p~_{t+1} + sigma_tj, midpoint rows a/2 . (p~_t + p~_{t+1}) + sigma'_tj
            sa_rows = self.r_s + self.nS + np.arange(self.nA).reshape(Ra, self.n_agent_rows)
            A.add(sa_rows.ravel(), iA.ravel(), 1.0)
            stage_rows = self.r_agents + np.arange(Ra * K).reshape(Ra, K)
            ids_agents.append(A.add(stage_rows[:, :, None], iE[1 : Ra + 1, None, :2]))
            A.add(stage_rows, iA[:, :K], 1.0)
            groups += [sa_rows, stage_rows]
            if self.agent_midpoints:
                mid_rows = stage_rows + Ra * K
                ids_agents.append(A.add(mid_rows[:, :, None], iE[:Ra, None, :2]))
                ids_agents.append(A.add(mid_rows[:, :, None], iE[1 : Ra + 1, None, :2]))
                A.add(mid_rows, iA[:, K:], 1.0)
                groups.append(mid_rows)
        self.A, slot_A = A.build()
        self._agent_slots = [slot_A[ids] for ids in ids_agents]  # A.data slots of the agents' normals
        t = np.arange(T)
        # [A_t B_t] as one (T, 3, 5) batch: the flat positions of its structural entries, and their slots in A.data
        self._dynamics = BlockScatter(
            slots=np.concatenate([slot_A[ids_A], slot_A[ids_B]], axis=1),
            index=np.concatenate(
                [
                    t[:, None] * 15 + s["A_rows"][None] * 5 + s["A_cols"][None],
                    t[:, None] * 15 + s["B_rows"][None] * 5 + 3 + s["B_cols"][None],
                ],
                axis=1,
            ),
        )
        self._normal_slots = slot_A[ids_normals]  # A.data slots of the half-spaces' normals a_{t,i}, (T, n_obs, 2)
        self._dynamics_block = np.zeros((T, 3, 5))
        return tuple(groups)

    def _build_hessian(self, iE: np.ndarray, iU: np.ndarray) -> None:
        """``P``'s pattern (upper triangle): the stage blocks of ``(e_t, u_t)`` and the terminal one of ``e_T``,
        scattered from one ``(T+1, 5, 5)`` batch (the terminal block in its 3x3 corner)."""
        T, s = self.T, self._pattern
        hs_rows, hs_cols, ht_rows, ht_cols = s["hs_rows"], s["hs_cols"], s["ht_rows"], s["ht_cols"]
        P = SparsityPattern((self.n, self.n))
        stage_vars = np.concatenate([iE[:-1], iU], axis=1)  # (T, 5): e_t, u_t (increasing)
        ids_HS = P.add(stage_vars[:, hs_rows], stage_vars[:, hs_cols])
        ids_HT = P.add(iE[T][ht_rows], iE[T][ht_cols])
        self.P, slot_P = P.build()
        t = np.arange(T)
        self._hessian = BlockScatter(
            slots=np.concatenate([slot_P[ids_HS].ravel(), slot_P[ids_HT]]),
            index=np.concatenate(
                [(t[:, None] * 25 + hs_rows[None] * 5 + hs_cols[None]).ravel(), T * 25 + ht_rows * 5 + ht_cols]
            ),
        )

    def _build_vectors(self) -> None:
        """``q``, ``l``, ``u`` with their constant parts (slack penalty, control bounds, ``S >= 0``), the box's
        faces and the weights the per-step fill multiplies by."""
        sc, T = self.scenario, self.T
        self.q = np.zeros(self.n)
        self.q[self.slices["S"]] = self.slack_penalty
        self.q[self.slices["A"]] = self.agent_penalty
        self.l = np.zeros(self.m)
        self.u = np.zeros(self.m)
        self.l[self.r_agents :] = -INF  # the agents' rows: inactive until a step fills them
        self.u[self.r_s : self.r_agents] = INF  # every slack >= 0
        lim = sc.limits
        self.u[self.r_obs : self.r_box] = INF
        xmin, xmax, ymin, ymax = lim.workspace
        mg = sc.safety_margin
        self._box_lo = np.array([xmin + mg, ymin + mg])
        self._box_hi = np.array([xmax - mg, ymax - mg])
        self._workspace = (xmin + mg, xmax - mg, ymin + mg, ymax - mg)  # box rows: set per window (linearise)
        self.l[self.r_u : self.r_s] = np.tile(lim.u_min, T)
        self.u[self.r_u : self.r_s] = np.tile(lim.u_max, T)
        self.u[self.r_agents :] = INF
        self.u_min, self.u_max = lim.u_min, lim.u_max
        self._two_gamma_t = (2.0 * sc.cost.gamma ** np.arange(T + 1))[:, None, None]  # t = 0..T
        self._heading_prox = np.zeros((1, 5, 5))
        self._heading_prox[0, 2, 2] = 2.0 * self.heading_reg
        self.Px, self.Ax = self.P.data, self.A.data  # the arrays a solver is fed (same memory)
        # chance constraints (mpc.controllers.chance): the model, and the margins of the current control step,
        # computed by the step's first linearisation (at its nominal) and kept for its later ones
        self.chance: ChanceModel | None = None
        self.margins: StageMargins | None = None

    def _build_views(self) -> None:
        """The views of ``q``, ``l``, ``u`` the hot path writes through, and its work arrays."""
        T, nE, nU, n_obs, K = self.T, self.nE, self.nU, self.n_rows, self.n_agents
        self._q_E = self.q[:nE].reshape(T + 1, 3)
        self._q_U = self.q[nE : nE + nU].reshape(T, 2)
        self._l_dyn = self.l[:nE].reshape(T + 1, 3)
        self._u_dyn = self.u[:nE].reshape(T + 1, 3)
        self._l_obs = self.l[self.r_obs : self.r_box].reshape(T, n_obs)
        self._l_box = self.l[self.r_box : self.r_u]
        self._u_box = self.u[self.r_box : self.r_u]
        self._l_box_faces = self._l_box.reshape(T, 4)[:, 0::2]  # (T, 2): the lower x and y faces' rows
        self._u_box_faces = self._u_box.reshape(T, 4)[:, 1::2]  # (T, 2): the upper ones
        # (1 or 2, agent_stages, K): the agents' stage rows' lower bounds, then their midpoint rows'
        self._l_agents = self.l[self.r_agents :].reshape(-1, self.agent_stages, K) if K else np.zeros((0, 0, 0))
        self._nominal = np.zeros((T + 1, 5, 1))  # (e^_t, u^_t), t = 0..T (u^_T = 0)
        self._jacobian = np.zeros((T + 1, 5, 5))  # residual Jacobians, the terminal one in its 3x3 corner
        self._residual = np.zeros((T + 1, 5, 1))

    # ------------------------------------------------------------------ layout
    def unpack(self, z: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Views ``E (T+1, 3)``, ``U (T, 2)``, ``S (T, n_slack)`` of a decision vector (the agents' slacks:
        :meth:`agent_slacks`)."""
        return (
            z[: self.nE].reshape(self.T + 1, 3),
            z[self.nE : self.nE + self.nU].reshape(self.T, 2),
            z[self.slices["S"]].reshape(self.T, self.n_slack),
        )

    def agent_slacks(self, z: np.ndarray) -> np.ndarray:
        """The view ``(agent_stages, K or 2 K)`` of a decision vector's agent slacks: stage rows, then midpoint
        rows."""
        return z[self.slices["A"]].reshape(self.agent_stages, self.n_agent_rows)

    def pack(self, E: np.ndarray, U: np.ndarray, S: np.ndarray | None = None) -> np.ndarray:
        """The decision vector of ``E``, ``U`` and ``S`` (zero slacks if ``None``)."""
        z = np.zeros(self.n)
        zE, zU, zS = self.unpack(z)
        zE[:], zU[:] = E, U
        if S is not None:
            zS[:] = S
        return z

    # ------------------------------------------------------------------ the per-step fill
    def window(self, window: np.ndarray) -> ReferenceWindow:
        """Everything the QP needs from a reference window ``(T+1, 3)``, precomputed."""
        return ReferenceWindow(window, self._box_lo, self._box_hi)

    def linearise(
        self,
        e0: np.ndarray,
        win: ReferenceWindow,
        E: np.ndarray,
        U: np.ndarray,
        extend_last: bool = False,
        obstacles: bool = True,
        y: np.ndarray | None = None,
        halfspaces: HalfSpaces | None = None,
    ) -> Linearisation:
        """Rewrite ``Px, Ax, q, l, u`` for the QP around the nominal ``(E, U)`` (``E[0]`` is ``e0``).

        ``extend_last`` first replaces ``E[-1]`` (in place) by the nonlinear step from
        ``(E[-2], U[-1])``, as a plan shifted by one step needs.  ``obstacles=False``
        leaves the obstacle rows out (lower bounds ``-inf``, same pattern): the
        obstacle-free QP of a cold start's first phase.  ``y``: the current dual estimate
        (OSQP's convention), for the gradient correction at stopped stages (see ``v_floor``).
        ``halfspaces``: a callable giving ``(a, b)`` at the nominal positions ``(T, 2)`` in place of
        :func:`mpc.geometry.tangent_halfspaces` (a homotopy class's sided tangents,
        :mod:`mpc.controllers.candidates`).  Returns the point it linearised at.
        """
        cost, Px, Ax = self.cost, self.Px, self.Ax
        Et = E[:-1]
        # dynamics: e_{t+1} - [A_t B_t] (e_t, u_t) = F_t - [A_t B_t] (e^_t, u^_t)
        F = error_step(Et, U, win.now, win.next, self.dt)
        if extend_last:
            E[-1] = F[-1]
        Aj, Bj = unicycle_jacobians(Et + win.now, U, self.dt)
        lift = None
        if self.v_floor and U[:, 0].min() < self.v_floor:
            # a (nearly) stopped stage: model the heading -> position coupling at v_floor (see the module
            # docstring); the dynamics' values stay exact, the gradient correction below keeps the fixed points
            lift_v = np.maximum(self.v_floor - U[:, 0], 0.0) * self.dt
            th = Et[:, 2] + win.now[:, 2]
            lift = (-np.sin(th) * lift_v, np.cos(th) * lift_v)  # inexact minus exact A_t[0:2, 2]
            Aj[:, 0, 2] += lift[0]
            Aj[:, 1, 2] += lift[1]
        nominal, AB = self._nominal, self._dynamics_block
        nominal[:, :3, 0] = E
        nominal[:-1, 3:, 0] = U
        AB[:, :, :3] = Aj
        AB[:, :, 3:] = Bj
        l_dyn = self._l_dyn
        l_dyn[0] = e0
        np.subtract(F, (AB @ nominal[:-1])[:, :, 0], out=l_dyn[1:])
        self._u_dyn[:] = l_dyn
        Ax[self._dynamics.slots] = np.negative(AB.take(self._dynamics.index))
        # cost, Gauss-Newton, stages t = 0..T in one batch (the terminal residual has 3 rows):
        #   H = 2 gamma^t J'J + heading proximal term,  g = 2 gamma^t J' rho - H z^
        J, res = self._jacobian, self._residual
        J[:-1] = cost.stage_residual_jacobian(Et)
        J[-1, :3, :3] = cost.terminal_residual_jacobian(E[-1])
        res[:-1, :, 0] = cost.stage_residual(Et, U)
        res[-1, :3, 0] = cost.terminal_residual(E[-1])
        JT = J.transpose(0, 2, 1)
        H = JT @ J
        H *= self._two_gamma_t
        H += self._heading_prox
        if self.terminal_value is not None:  # V ~ V^ + g'(e - e^) + 1/2 (e - e^)' H+ (e - e^), weight gamma^T
            _, grad_V, hess_V = self.terminal_value.quadratic_model(self.terminal_stage, E[-1])
            H[-1, :3, :3] = 0.5 * self._two_gamma_t[-1] * hess_V + self._heading_prox[0, :3, :3]
        Px[self._hessian.slots] = H.take(self._hessian.index)
        g = JT @ res
        g *= self._two_gamma_t[:, :, :1]
        if self.terminal_value is not None:
            g[-1, :3, 0] = 0.5 * self._two_gamma_t[-1, 0, 0] * grad_V
        g -= H @ nominal
        self._q_E[:] = g[:, :3, 0]
        self._q_U[:] = g[:-1, 3:, 0]
        if lift is not None and y is not None:
            # adjoint correction q += (A_exact - A_model)' y: the QP's KKT conditions at the nominal are the NLP's
            y_dyn = y[3 : self.nE].reshape(self.T, 3)
            self._q_E[:-1, 2] += lift[0] * y_dyn[:, 0] + lift[1] * y_dyn[:, 1]
        # obstacles: tangent half-spaces at the nominal positions p^_t = e^_t + r_t, t = 1..T
        a = None  # the half-spaces' normals of every disc (the chance constraints' margins are per disc)
        if self.n_obs:
            if obstacles:
                points = E[1:, :2] + win.next_xy
                a, b = (
                    tangent_halfspaces(points, self.centers, self.radii, win.directions)
                    if halfspaces is None
                    else halfspaces(points)
                )
                rows_a = a
                if self.slotted:  # each stage's rows hold its nearest discs
                    idx = self.disc_index = nearest_slots(disc_distances(points, self.centers, self.radii), self.n_rows)
                    rows_a, b = np.take_along_axis(a, idx[..., None], axis=1), np.take_along_axis(b, idx, axis=1)
                Ax[self._normal_slots] = rows_a
                np.subtract(b, (rows_a @ win.next_xy_col)[:, :, 0], out=self._l_obs)
            else:
                self._l_obs[:] = -INF
        if self.n_agents:
            self._agent_rows(win, E, obstacles)
        # workspace (shrunk by the margin) around the reference: depends on the window only
        self._l_box[:] = win.box_l
        self._u_box[:] = win.box_u
        if self.chance is not None:
            self._tighten(win, E, Aj, Bj, a, obstacles)
        return Linearisation(e0, win, E, U, y, obstacles, self.margins, self.agents if obstacles else None)

    def _agent_rows(self, win: ReferenceWindow, E: np.ndarray, active: bool) -> None:
        """The agents' rows at the nominal errors ``E``: each slot's half-space tangent to its kept-out disc at the
        nominal point (stage rows) and at the nominal segment's midpoint (midpoint rows); an unused slot, every
        slot without this step's :attr:`agents` or with ``active`` False (a cold start's first phase), inactive."""
        ag, Ax, la = self.agents, self.Ax, self._l_agents
        if ag is None or not active:
            la[:] = -INF
            return
        Ra = self.agent_stages
        p = E[: Ra + 1, :2] + win.ref[: Ra + 1, :2]
        points = (p[1:], win.next_xy[:Ra]), (0.5 * (p[:-1] + p[1:]), win.mid_xy[:Ra])  # nominal, reference
        for g, ((centers, radii, used), (nominal, ref_xy)) in enumerate(zip(ag.groups(), points, strict=False)):
            a, b = stage_halfspaces(nominal, centers, radii, win.directions[:Ra])
            a[~used] = 0.0
            np.subtract(b, (a * ref_xy[:, None, :]).sum(-1), out=la[g])
            la[g][~used] = -INF
            if g == 0:
                Ax[self._agent_slots[0]] = a
            else:
                Ax[self._agent_slots[1]] = Ax[self._agent_slots[2]] = 0.5 * a

    def _tighten(
        self,
        win: ReferenceWindow,
        E: np.ndarray,
        Aj: np.ndarray,
        Bj: np.ndarray,
        normals: np.ndarray | None,
        obstacles: bool,
    ) -> None:
        """Chance constraints: each stage's half-spaces and box faces moved in by its margin.

        The margins are those of the step's nominal (its first linearisation, with this model's
        ``A_t, B_t``: ``v_floor`` included), fixed for the step's later linearisations; the owner
        clears :attr:`margins` at each new step."""
        m = self.margins
        if m is None:
            chance = self.chance
            assert chance is not None
            points = E[1:, :2] + win.next_xy if normals is None else None  # normals at the nominal, if not given
            m = self.margins = chance.stage_margins(Aj, Bj, normals, points, win.directions)
        if self.n_obs and obstacles:
            idx = self.disc_index
            discs = m.discs if idx is None or not self.slotted else np.take_along_axis(m.discs, idx, axis=1)
            self._l_obs += discs
        self._l_box_faces += m.box
        self._u_box_faces -= m.box

    def matrices(self) -> tuple[sp.csc_matrix, np.ndarray, sp.csc_matrix, np.ndarray, np.ndarray]:
        """The current QP as ``(P_full, q, A, l, u)`` copies (``P`` symmetrised, infinities as ``inf``)."""
        P = self.P.copy()
        P_full = (P + sp.triu(P, 1).T).tocsc()
        l, u = self.l.copy(), self.u.copy()
        l[l <= -INF], u[u >= INF] = -np.inf, np.inf
        return P_full, self.q.copy(), self.A.copy(), l, u

    # ------------------------------------------------------------------ merit (SQP line search)
    def merit(
        self, e0: np.ndarray, win: ReferenceWindow, z: np.ndarray, mu: float, nu: float, obstacles: bool = True
    ) -> float:
        """L1 merit of a plan: its cost, ``nu`` times distance/box violations, ``mu`` times dynamics defects
        (``obstacles=False``: without the obstacles, as in :meth:`linearise`)."""
        return merit_value(self.merit_parts(e0, win, z, obstacles), mu, nu)

    def merit_parts(
        self, e0: np.ndarray, win: ReferenceWindow, z: np.ndarray, obstacles: bool = True
    ) -> tuple[float, float, float]:
        """``(plan cost, distance and box violations, dynamics defects)`` of :meth:`merit`, which a line search
        keeps for the accepted plan (the next iteration's merit there, with its own weights, costs no work)."""
        E, U, _ = self.unpack(z)
        F = error_step(E[:-1], U, win.now, win.next, self.dt)
        defect = np.abs(E[1:] - F).sum() + np.abs(E[0] - e0).sum()
        p = E[1:, :2] + win.next_xy
        m = self.margins if self.chance is not None else None
        if m is None:
            viol = np.maximum(-box_distance(p, self._workspace), 0.0).sum()
        else:  # chance constraints: every stage's faces and discs moved in by its margins
            xmin, xmax, ymin, ymax = self._workspace
            mx, my = m.box[:, 0], m.box[:, 1]
            viol = np.maximum(-box_distance(p, (xmin + mx, xmax - mx, ymin + my, ymax - my)), 0.0).sum()
        if self.n_obs and obstacles:
            d = disc_distances(p, self.centers, self.radii)
            viol += np.maximum(-(d if m is None else d - m.discs), 0.0).sum()
        if self.agents is not None and obstacles:  # the agents' slacks, at their penalty's share of nu
            viol += self.agent_penalty / self.slack_penalty * self.agent_violation(E[:, :2] + win.ref[:, :2])
        tv = self.terminal_value  # V in place of l_T, same weight gamma^T
        cost = self.cost.plan_cost(E, U, None if tv is None else tv.at_stage(self.terminal_stage))
        return cost, viol, defect

    def agent_violation(self, p: np.ndarray) -> float:
        """How far the positions ``p`` ``(T+1, 2)`` go into this step's slots' kept-out discs, summed over the
        stage rows and the midpoint rows (each its own slack)."""
        ag, Ra = self.agents, self.agent_stages
        if ag is None:
            return 0.0
        p = p[: Ra + 1]
        points = p[1:, None], 0.5 * (p[:-1] + p[1:])[:, None]
        depth = [
            np.where(used, radii - np.linalg.norm(q - centers, axis=-1), 0.0)
            for (centers, radii, used), q in zip(ag.groups(), points, strict=False)
        ]
        return float(sum(np.maximum(d, 0.0).sum() for d in depth))


def merit_value(parts: tuple[float, float, float], mu: float, nu: float) -> float:
    """The merit ``cost + nu * violations + mu * defects`` of :meth:`LinearisedQP.merit_parts`' parts."""
    cost, viol, defect = parts
    return cost + nu * viol + mu * defect
