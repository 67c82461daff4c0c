"""Convex CEC: the tracking problem linearised around a nominal plan, as one sparse QP.

Variables, in three blocks ``z = (E, U, S)``: errors ``E = (e_0..e_T)``, controls
``U = (u_0..u_{T-1})`` and slacks ``S = (s_1..s_T)`` (one per obstacle plus one
for the box, per step, as in :mod:`mpc.controllers.nlp`).  Around a
nominal plan ``(E^, U^)`` (the previous plan shifted by one step; at a cold
start the rollout of :func:`~mpc.controllers.nlp.feedforward_guess`):

* dynamics, linearised (``A_t, B_t`` from :func:`mpc.dynamics.unicycle_jacobians`
  at ``x^_t = e^_t + r_t``)::

      e_0 = e(x_k)
      e_{t+1} - A_t e_t - B_t u_t = f(e^_t + r_t, u^_t) - r_{t+1} - A_t e^_t - B_t u^_t

* cost, Gauss-Newton: with the residuals ``rho`` of :class:`mpc.cost.TrackingCost`
  (``l = ||rho||^2``) and their Jacobians ``J`` at the nominal,
  ``l(z) ~ ||rho^ + J (z - z^)||^2``, i.e. ``1/2 z' P z + q' z`` with
  ``P = 2 gamma^t J'J`` and ``q = 2 gamma^t J'(rho^ - J z^)``, the
  terminal stage alike.  The heading
  residual ``sqrt(q) (1 - cos e_theta)`` has Jacobian ``sqrt(q) sin e_theta``,
  which vanishes at zero error, so ``P`` alone is singular in the headings.  A
  proximal term ``heading_reg (e_theta,t - e^_theta,t)^2`` (every ``t``) makes it
  positive definite there (``P += 2 heading_reg``, ``q -= 2 heading_reg e^_theta``);
  it is zero at a fixed point, so converged SQP solves the NLP itself, not a
  regularised one.
* obstacles: disc ``i`` (radius plus ``safety_margin``) becomes the half-space
  tangent to it at the nominal position's projection onto its circle
  (:func:`mpc.geometry.tangent_halfspaces`), ``a . (p~_t + r_t) + s_{t,i} >= a . c_i + R_i``.
  That is exactly the linearisation of ``||p - c_i|| >= R_i`` at the nominal point,
  and every point of the half-space is outside the disc.
* workspace shrunk by the margin, one slack per step for its four faces;
  control bounds; ``S >= 0``; ``slack_penalty * sum S`` in the cost (exact L1
  penalty: the QP is always feasible).

The matrices are stage-wise sparse (CSC) with a pattern fixed when the
controller is built; a step rewrites their values through index arrays computed
once (:class:`LinearisedQP`), updates OSQP's ``q, l, u, Px, Ax`` and warm-starts
primal and dual from the shifted previous solution.

* stopped stages: at ``v^_t = 0`` the position does not depend on the heading to first
  order, so a QP around a stopped plan cannot plan "turn, then drive" and the stopped
  plan is a fixed point of Gauss-Newton SQP (IPOPT's exact Hessian keeps that coupling,
  through the term ``v cos(theta)``).  Stages with ``v^_t < v_floor`` get the heading
  column of ``A_t`` at ``v = v_floor`` (the dynamics' values stay exact), and the gradient
  gets the adjoint correction ``q += (A_exact - A_model)' y^`` (``y^``: the warm-start
  duals; OSQP's convention ``P z + q + A' y = 0``), so the QP's
  KKT conditions at the nominal are the NLP's and converged SQP still solves the NLP.
  Without it figure8.toml's robot stopped behind the small obstacle, facing it, while
  the noise pushed it in (RTI: cost 2365, 3 collisions; SQP: 2601, 4).

**RTI / SQP.**  ``sqp_iters = 1`` solves one QP per step (real-time iteration).
With more, the linearisation is repeated around the new iterate, each step
``d = z_QP - z^`` damped by a backtracking line search on the L1 merit function
``plan cost + slack_penalty * (distance violations) + mu * ||dynamics defects||_1``
(``mu`` above the QP's dynamics multipliers), until ``max |alpha d| <= sqp_tol``.

**Cold starts** (the first step, and the first after a failure) iterate to convergence in
RTI mode too, in two phases (:meth:`ConvexMPC._cold_start`): SQP without the obstacle rows
from the feed-forward rollout, then SQP with the half-spaces at that plan.  The rollout
ignores the obstacles, and half-spaces at its points inside a disc pick their sides by
accident: on the default scenario at T >= 20 it crosses the centre of the disc at (1, 2)
and the single QP sent the plan over the disc's top, a local optimum 3-4x as costly as
IPOPT's that the closed loop followed for ~20 steps (closed-loop cost ~770 against ~643).
An RTI step whose QP moves ``u_0`` by more than ``rti_step_limit`` from the nominal (a jump
the linearisation cannot vouch for, e.g. from "stop and turn" to full speed beside the disc
at (-2, -2)) is iterated to convergence the same way.  These solves use a second OSQP
object on the same arrays, set up for accuracy (``cold_eps``); a cold start also restarts
OSQP's adapted step size ``rho``, so a controller that ran before repeats a fresh one's run.

**OSQP step size.**  At OSQP's default ``adaptive_rho_tolerance = 5``, warm starts whose duals
are of the size of ``slack_penalty`` (an active slack) could make ``rho`` oscillate (hundreds
of updates) until ``max_iter``, at the tight tolerances of SQP: figure8.toml's ``osqp-sqp``
failed twice so; on the default scenario, seeds 0-9, 9 failures in all at T = 10, 27 at
T = 20.  The tight solves use 20; a QP OSQP still does not finish from a warm start is solved
once more from the primal guess alone, ``rho`` restarted.  RTI keeps OSQP's 5: its loose QPs
did not fail so, and 20 changed only which local optimum the closed loop happened to follow.

**qpsolvers backends** get the objective scaled by ``10 / slack_penalty`` (a constant factor:
same minimiser; duals rescaled).  At its natural scale ProxQP declared feasible QPs
``PROXQP_PRIMAL_INFEASIBLE`` (its infeasibility test is not scale invariant; neither infinite
bounds nor warm starts mattered): default scenario, seed 10, 4 failures at T = 20, 2 at T = 10
and at T = 40; none scaled, and each solve faster (T = 40: 257 -> 9 ms).  Other backends
give the same plans either way.  ProxQP's default ``eps_abs = 1e-3`` (laxer than the others')
is then relative to the scaled objective, so its plans are less accurate than daqp's, piqp's
or clarabel's.
"""
from __future__ import annotations

import math
import warnings
from typing import Any

import numpy as np
import scipy.sparse as sp

from ..cost import TrackingCost
from ..dynamics import error_step, unicycle_jacobians
from ..geometry import box_distance, disc_distances, tangent_halfspaces, wrap_angle
from ..scenario import Scenario
from .base import Controller, Decision, OptionError
from .nlp import feedforward_guess, reanchor_plan

INF = 1e30  # OSQP's infinity


def _structural_mask(blocks: np.ndarray) -> np.ndarray:
    """Entries of a batch of matrices that are non-zero anywhere in the batch."""
    return np.any(blocks != 0.0, axis=0)


class _Pattern:
    """COO triplets collected while laying out a matrix, then mapped into its CSC ``data``."""

    def __init__(self, shape: tuple[int, int]):
        self.shape = shape
        self.rows: list[np.ndarray] = []
        self.cols: list[np.ndarray] = []
        self.vals: list[np.ndarray] = []
        self.count = 0

    def add(self, rows, cols, vals=0.0) -> np.ndarray:
        """Add entries (broadcast together); returns their COO ids, same shape."""
        rows, cols, vals = np.broadcast_arrays(np.asarray(rows), np.asarray(cols), np.asarray(vals, float))
        ids = self.count + np.arange(rows.size).reshape(rows.shape)
        self.count += rows.size
        self.rows.append(rows.ravel())
        self.cols.append(cols.ravel())
        self.vals.append(vals.ravel())
        return ids

    def build(self) -> tuple[sp.csc_matrix, np.ndarray]:
        """The CSC matrix and ``pos``: ``pos[id]`` is where COO entry ``id`` sits in ``data``."""
        rows, cols = np.concatenate(self.rows), np.concatenate(self.cols)
        ids = np.arange(self.count, dtype=float) + 1.0  # +1: an id of 0 must not vanish
        M = sp.csc_matrix((ids, (rows, cols)), shape=self.shape)
        M.sort_indices()
        if M.nnz != self.count:
            raise ValueError("QP pattern has duplicate entries")
        pos = np.empty(self.count, dtype=np.intp)
        pos[M.data.astype(np.intp) - 1] = np.arange(M.nnz)
        M.data[:] = np.concatenate(self.vals)[M.data.astype(np.intp) - 1]
        return M, pos


class ReferenceWindow:
    """A reference window ``r_0..r_T`` (heading unwrapped) and what the QP derives from it alone."""

    __slots__ = ("ref", "now", "next", "next_xy", "next_xy_col", "directions", "box_l", "box_u")

    def __init__(self, ref: np.ndarray, box_lo: np.ndarray, box_hi: np.ndarray):
        ref = np.array(ref, dtype=float)
        ref.setflags(write=False)
        self.ref, self.now, self.next = ref, ref[:-1], ref[1:]
        self.next_xy = np.ascontiguousarray(ref[1:, :2])
        self.next_xy_col = self.next_xy[:, :, None]
        # where a nominal point sits at an obstacle centre, its half-space faces along the reference
        self.directions = np.column_stack([np.cos(ref[1:, 2]), np.sin(ref[1:, 2])])
        T = len(ref) - 1
        self.box_l = np.empty((T, 4))
        self.box_u = np.empty((T, 4))
        self.box_l[:, [1, 3]] = -INF
        self.box_u[:, [0, 2]] = INF
        self.box_l[:, 0] = box_lo[0] - ref[1:, 0]
        self.box_u[:, 1] = box_hi[0] - ref[1:, 0]
        self.box_l[:, 2] = box_lo[1] - ref[1:, 1]
        self.box_u[:, 3] = box_hi[1] - ref[1:, 1]
        self.box_l, self.box_u = self.box_l.ravel(), self.box_u.ravel()


class LinearisedQP:
    """The QP's fixed sparsity pattern and the per-step fill of its values.

    ``P`` (upper triangle), ``A`` (CSC) and ``q, l, u`` live in preallocated
    arrays (``Px``, ``Ax``, ``q``, ``l``, ``u``) that :meth:`linearise` rewrites in place.
    """

    def __init__(self, scenario: Scenario, T: int, *, slack_penalty: float = 1e4, heading_reg: float = 1e-3,
                 v_floor: float = 0.05):
        self.scenario, self.T = scenario, T
        self.cost = TrackingCost.from_weights(scenario.cost)
        self.dt = scenario.dt
        self.slack_penalty = float(slack_penalty)
        self.heading_reg = float(heading_reg)
        self.v_floor = float(v_floor)
        if self.v_floor < 0:
            raise ValueError("v_floor must be >= 0")
        if self.heading_reg <= 0:
            raise ValueError("heading_reg must be > 0 (it makes P positive definite in the headings)")
        self.n_obs = n_obs = len(scenario.obstacles)
        self.n_slack = ns = n_obs + 1
        self.centers = scenario.obstacle_centers
        self.radii = scenario.obstacle_radii + scenario.safety_margin
        self.nE, self.nU, self.nS = nE, nU, nS = 3 * (T + 1), 2 * T, ns * T
        self.n = n = nE + nU + nS
        t = np.arange(T)
        iE = np.arange(nE).reshape(T + 1, 3)
        iU = nE + np.arange(nU).reshape(T, 2)
        iS = nE + nU + np.arange(nS).reshape(T, ns)
        self.slices = {"E": slice(0, nE), "U": slice(nE, nE + nU), "S": slice(nE + nU, n)}

        # ---- structural masks of the blocks that change (from the shared Jacobians at random points)
        rng = np.random.default_rng(0)
        xs, us = rng.normal(size=(8, 3)), rng.uniform(0.1, 1.0, size=(8, 2))
        Aj, Bj = unicycle_jacobians(xs, us, self.dt)
        self._mA, self._mB = np.nonzero(_structural_mask(Aj)), np.nonzero(_structural_mask(Bj))
        Js = self.cost.stage_residual_jacobian(rng.normal(size=(8, 3)))
        Jt = self.cost.terminal_residual_jacobian(rng.normal(size=(8, 3)))
        HS = _structural_mask(np.einsum("bki,bkj->bij", Js, Js)) | np.eye(5, dtype=bool)
        HT = _structural_mask(np.einsum("bki,bkj->bij", Jt, Jt)) | np.eye(3, dtype=bool)
        self._mHS, self._mHT = np.nonzero(np.triu(HS)), np.nonzero(np.triu(HT))

        # ---- rows: costate (e_0 = e0, then the dynamics), obstacles, box, u bounds, s >= 0
        self.r_obs = nE
        self.r_box = self.r_obs + T * n_obs
        self.r_u = self.r_box + 4 * T
        self.r_s = self.r_u + nU
        self.m = m = self.r_s + nS
        A = _Pattern((m, n))
        dyn_rows = np.arange(nE).reshape(T + 1, 3)
        A.add(dyn_rows, iE, 1.0)                                    # e_{t+1} (and e_0)
        ar, ac = self._mA
        idA = A.add(dyn_rows[1:][:, ar], iE[:-1][:, ac])             # -A_t e_t
        br, bc = self._mB
        idB = A.add(dyn_rows[1:][:, br], iU[:, bc])                  # -B_t u_t
        obs_rows = self.r_obs + np.arange(T * n_obs).reshape(T, n_obs)
        idObs = A.add(obs_rows[:, :, None], iE[1:, None, :2])        # a . p~_{t+1}
        A.add(obs_rows, iS[:, :n_obs], 1.0)                          # + s_{t,i}
        box_rows = self.r_box + np.arange(4 * T).reshape(T, 4)
        A.add(box_rows, iE[1:][:, [0, 0, 1, 1]], 1.0)
        A.add(box_rows, iS[:, n_obs:n_obs + 1], np.array([1.0, -1.0, 1.0, -1.0]))
        A.add(self.r_u + np.arange(nU), iU.ravel(), 1.0)
        A.add(self.r_s + np.arange(nS), iS.ravel(), 1.0)
        self.A, posA = A.build()
        # [A_t B_t] as one (T, 3, 5) block: flat positions of its structural entries, and their slots in A.data
        self._dAB = np.concatenate([posA[idA], posA[idB]], axis=1)
        self._fAB = np.concatenate([t[:, None] * 15 + ar[None] * 5 + ac[None],
                                    t[:, None] * 15 + br[None] * 5 + 3 + bc[None]], axis=1)
        self._dObs = posA[idObs]
        self._AB = np.zeros((T, 3, 5))

        P = _Pattern((n, n))
        hr, hc = self._mHS
        stage_vars = np.concatenate([iE[:-1], iU], axis=1)          # (T, 5): e_t, u_t (increasing)
        idHS = P.add(stage_vars[:, hr], stage_vars[:, hc])
        tr, tc = self._mHT
        idHT = P.add(iE[T][tr], iE[T][tc])
        self.P, posP = P.build()
        # stage and terminal Hessian blocks live in one (T+1, 5, 5) batch (the terminal one in its 3x3 corner)
        self._dH = np.concatenate([posP[idHS].ravel(), posP[idHT]])
        self._fH = np.concatenate([(t[:, None] * 25 + hr[None] * 5 + hc[None]).ravel(), T * 25 + tr * 5 + tc])

        # ---- vectors: constant parts once
        self.q = np.zeros(n)
        self.q[self.slices["S"]] = self.slack_penalty
        self.l = np.zeros(m)
        self.u = np.zeros(m)
        lim = scenario.limits
        self.u[self.r_obs:self.r_box] = INF
        xmin, xmax, ymin, ymax = lim.workspace
        mg = scenario.safety_margin
        self._box_lo = np.array([xmin + mg, ymin + mg])
        self._box_hi = np.array([xmax - mg, ymax - mg])
        self._workspace = (xmin + mg, xmax - mg, ymin + mg, ymax - mg)   # box rows: set per window (linearise)
        self.l[self.r_u:self.r_s] = np.tile(lim.u_min, T)
        self.u[self.r_u:self.r_s] = np.tile(lim.u_max, T)
        self.l[self.r_s:] = 0.0
        self.u[self.r_s:] = INF
        self.u_min, self.u_max = lim.u_min, lim.u_max
        self._disc2 = (2.0 * scenario.cost.gamma ** np.arange(T + 1))[:, None, None]   # 2 gamma^t, t = 0..T
        self._reg = np.zeros((1, 5, 5))
        self._reg[0, 2, 2] = 2.0 * self.heading_reg
        self.Px, self.Ax = self.P.data, self.A.data  # the arrays OSQP is fed (same memory)

        # ---- views the hot path writes through
        self._q_E = self.q[:nE].reshape(T + 1, 3)
        self._q_U = self.q[nE:nE + nU].reshape(T, 2)
        self._l_dyn = self.l[:nE].reshape(T + 1, 3)
        self._u_dyn = self.u[:nE].reshape(T + 1, 3)
        self._l_obs = self.l[self.r_obs:self.r_box].reshape(T, n_obs)
        self._l_box = self.l[self.r_box:self.r_u]
        self._u_box = self.u[self.r_box:self.r_u]
        self._zbar = np.zeros((T + 1, 5, 1))     # (e^_t, u^_t), t = 0..T (u^_T = 0)
        self._J = np.zeros((T + 1, 5, 5))        # residual Jacobians, the terminal one in its 3x3 corner
        self._res = np.zeros((T + 1, 5, 1))

        # ---- warm-start shifts: stage s -> s + 1 (the last stage keeps its own)
        def shifted(index: np.ndarray) -> np.ndarray:
            return np.concatenate([index[1:], index[-1:]]).ravel()
        self.shift_x = np.concatenate([shifted(iE), shifted(iU), shifted(iS)])
        self.shift_y = np.concatenate([shifted(dyn_rows), shifted(obs_rows), shifted(box_rows),
                                       shifted(self.r_u + np.arange(nU).reshape(T, 2)),
                                       shifted(self.r_s + np.arange(nS).reshape(T, ns))])

    # ------------------------------------------------------------------ layout
    def unpack(self, z: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Views ``E (T+1, 3)``, ``U (T, 2)``, ``S (T, n_slack)`` of a decision vector."""
        return (z[:self.nE].reshape(self.T + 1, 3), z[self.nE:self.nE + self.nU].reshape(self.T, 2),
                z[self.nE + self.nU:].reshape(self.T, self.n_slack))

    def pack(self, E: np.ndarray, U: np.ndarray, S: np.ndarray | None = None) -> np.ndarray:
        z = np.zeros(self.n)
        zE, zU, zS = self.unpack(z)
        zE[:], zU[:] = E, U
        if S is not None:
            zS[:] = S
        return z

    # ------------------------------------------------------------------ the per-step fill
    def window(self, window: np.ndarray) -> "ReferenceWindow":
        """Everything the QP needs from a reference window ``(T+1, 3)``, precomputed."""
        return ReferenceWindow(window, self._box_lo, self._box_hi)

    def linearise(self, e0: np.ndarray, win: "ReferenceWindow", E: np.ndarray, U: np.ndarray,
                  extend_last: bool = False, obstacles: bool = True, y: np.ndarray | None = None) -> None:
        """Rewrite ``Px, Ax, q, l, u`` for the QP around the nominal ``(E, U)`` (``E[0]`` is ``e0``).

        ``extend_last`` first replaces ``E[-1]`` (in place) by the nonlinear step from
        ``(E[-2], U[-1])``, as a plan shifted by one step needs.  ``obstacles=False``
        leaves the obstacle rows out (lower bounds ``-inf``, same pattern): the
        obstacle-free QP of a cold start's first phase.  ``y``: the current dual estimate
        (OSQP's convention), for the gradient correction at stopped stages (see ``v_floor``).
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
            # a (nearly) stopped stage: position does not depend on heading to first order, so a QP there
            # cannot plan "turn, then drive" and a stopped plan is a fixed point; model that coupling at
            # v_floor instead (dynamics values stay exact; the gradient correction below keeps the fixed points)
            lift = np.maximum(self.v_floor - U[:, 0], 0.0) * self.dt
            th = Et[:, 2] + win.now[:, 2]
            lift = (-np.sin(th) * lift, np.cos(th) * lift)    # inexact minus exact A_t[0:2, 2]
            Aj[:, 0, 2] += lift[0]
            Aj[:, 1, 2] += lift[1]
        zbar, AB = self._zbar, self._AB
        zbar[:, :3, 0] = E
        zbar[:-1, 3:, 0] = U
        AB[:, :, :3] = Aj
        AB[:, :, 3:] = Bj
        l_dyn = self._l_dyn
        l_dyn[0] = e0
        np.subtract(F, (AB @ zbar[:-1])[:, :, 0], out=l_dyn[1:])
        self._u_dyn[:] = l_dyn
        Ax[self._dAB] = np.negative(AB.take(self._fAB))
        # cost, Gauss-Newton, stages t = 0..T in one batch (the terminal residual has 3 rows):
        #   H = 2 gamma^t J'J + heading proximal term,  g = 2 gamma^t J' rho - H z^
        J, res = self._J, self._res
        J[:-1] = cost.stage_residual_jacobian(Et)
        J[-1, :3, :3] = cost.terminal_residual_jacobian(E[-1])
        res[:-1, :, 0] = cost.stage_residual(Et, U)
        res[-1, :3, 0] = cost.terminal_residual(E[-1])
        JT = J.transpose(0, 2, 1)
        H = JT @ J
        H *= self._disc2
        H += self._reg
        Px[self._dH] = H.take(self._fH)
        g = JT @ res
        g *= self._disc2[:, :, :1]
        g -= H @ zbar
        self._q_E[:] = g[:, :3, 0]
        self._q_U[:] = g[:-1, 3:, 0]
        if lift is not None and y is not None:
            # adjoint correction q += (A_exact - A_model)' y: the QP's KKT conditions at the nominal are the
            # NLP's, so converged SQP still solves the NLP (y: the dual estimate, OSQP's sign convention)
            y_dyn = y[3:self.nE].reshape(self.T, 3)
            self._q_E[:-1, 2] += lift[0] * y_dyn[:, 0] + lift[1] * y_dyn[:, 1]
        # obstacles: tangent half-spaces at the nominal positions p^_t = e^_t + r_t, t = 1..T
        if self.n_obs:
            if obstacles:
                a, b = tangent_halfspaces(E[1:, :2] + win.next_xy, self.centers, self.radii, win.directions)
                Ax[self._dObs] = a
                np.subtract(b, (a @ win.next_xy_col)[:, :, 0], out=self._l_obs)
            else:
                self._l_obs[:] = -INF
        # workspace (shrunk by the margin) around the reference: depends on the window only
        self._l_box[:] = win.box_l
        self._u_box[:] = win.box_u

    def matrices(self) -> tuple[sp.csc_matrix, np.ndarray, sp.csc_matrix, np.ndarray, np.ndarray]:
        """The current QP as ``(P_full, q, A, l, u)`` copies (``P`` symmetrised, infinities as ``inf``)."""
        P = self.P.copy()
        P_full = (P + sp.triu(P, 1).T).tocsc()
        l, u = self.l.copy(), self.u.copy()
        l[l <= -INF], u[u >= INF] = -np.inf, np.inf
        return P_full, self.q.copy(), self.A.copy(), l, u

    # ------------------------------------------------------------------ merit (SQP line search)
    def merit(self, e0: np.ndarray, win: "ReferenceWindow", z: np.ndarray, mu: float, nu: float,
              obstacles: bool = True) -> float:
        """L1 merit of a plan: its cost, ``nu`` times distance/box violations, ``mu`` times dynamics defects
        (``obstacles=False``: without the obstacles, as in :meth:`linearise`)."""
        E, U, _ = self.unpack(z)
        F = error_step(E[:-1], U, win.now, win.next, self.dt)
        defect = np.abs(E[1:] - F).sum() + np.abs(E[0] - e0).sum()
        p = E[1:, :2] + win.next_xy
        viol = np.maximum(-box_distance(p, self._workspace), 0.0).sum()
        if self.n_obs and obstacles:
            viol += np.maximum(-disc_distances(p, self.centers, self.radii), 0.0).sum()
        return self.cost.plan_cost(E, U) + nu * viol + mu * defect


# ----------------------------------------------------------------------------- solvers
_OSQP_TRUSTED = {1: "solved", 2: "solved inaccurate"}


class _OSQPBackend:
    """The QP in one OSQP object, set up once; each solve updates values and warm-starts.

    The raw extension object is called directly when present (osqp 1.x), skipping
    the Python wrapper's per-call copies; the public API is the fallback.
    """

    dual_warm_start = True

    def __init__(self, qp: LinearisedQP, settings: dict[str, Any]):
        import osqp

        self.qp = qp
        self.prob = osqp.OSQP()
        self.prob.setup(qp.P, qp.q, qp.A, qp.l, qp.u, **settings)
        self.rho0 = float(self.prob.settings.rho)
        raw = getattr(self.prob, "_solver", None)
        needed = ("update_data_vec", "update_data_mat", "warm_start", "solve", "info", "solution")
        self._raw = raw if raw is not None and all(hasattr(raw, a) for a in needed) else None
        statuses = osqp.SolverStatus
        self.status_words = {int(v): k.removeprefix("OSQP_").lower().replace("_", " ")
                             for k, v in statuses.__members__.items()}

    def solve(self, x0: np.ndarray, y0: np.ndarray | None) -> tuple[int, np.ndarray, np.ndarray, int]:
        qp, raw = self.qp, self._raw
        if raw is not None:
            raw.update_data_vec(q=qp.q, l=qp.l, u=qp.u)
            raw.update_data_mat(P_x=qp.Px, P_i=None, A_x=qp.Ax, A_i=None)
            raw.warm_start(x0, y0 if y0 is not None else np.zeros(qp.m))
            raw.solve()
            info = raw.info
            return int(info.status_val), raw.solution.x, raw.solution.y, int(info.iter)
        self.prob.update(q=qp.q, l=qp.l, u=qp.u, Px=qp.Px, Ax=qp.Ax)
        self.prob.warm_start(x=x0, y=y0 if y0 is not None else np.zeros(qp.m))
        res = self.prob.solve(raise_error=False)
        return int(res.info.status_val), res.x, res.y, int(res.info.iter)

    def set_max_iter(self, n: int) -> None:
        self.prob.update_settings(max_iter=int(n))

    def restart(self) -> None:
        """Forget what OSQP adapted during earlier solves (its step size ``rho``), so that a cold
        start solves the same QPs whatever ran before (one refactorisation; cold starts only)."""
        self.prob.update_settings(rho=self.rho0)


class _QpsolversBackend:
    """The same QP through :func:`qpsolvers.solve_problem` (rebuilt per solve; primal warm start)."""

    dual_warm_start = False

    def __init__(self, qp: LinearisedQP, solver: str, settings: dict[str, Any]):
        import qpsolvers

        if solver not in qpsolvers.available_solvers:
            raise ValueError(f"qpsolvers backend '{solver}' is not installed; "
                             f"installed: {', '.join(sorted(qpsolvers.available_solvers))}")
        self.qp, self.solver, self.settings = qp, solver, settings
        self.dense = solver not in qpsolvers.sparse_solvers
        self._qpsolvers = qpsolvers
        # rows as qpsolvers wants them: equalities, then inequalities G z <= h; bounds on variables
        self.eq = np.arange(qp.r_obs)
        self.status_words = {True: "solved", False: "not solved"}
        self.objective_scale = 10.0 / qp.slack_penalty
        self.lb = np.full(qp.n, -np.inf)   # variable bounds: controls and slacks (constant)
        self.ub = np.full(qp.n, np.inf)
        self.lb[qp.slices["U"]], self.ub[qp.slices["U"]] = np.tile(qp.u_min, qp.T), np.tile(qp.u_max, qp.T)
        self.lb[qp.slices["S"]] = 0.0

    def solve(self, x0: np.ndarray, y0: np.ndarray | None) -> tuple[bool, np.ndarray, np.ndarray, int]:
        qp, qps = self.qp, self._qpsolvers
        P, q, A, l, u = qp.matrices()
        A = A.tocsr()
        # the rows' finite sides only (which are finite changes: a cold start's first phase drops the obstacles)
        rows = np.arange(qp.r_obs, qp.r_u)
        lower, upper = rows[np.isfinite(l[rows])], rows[np.isfinite(u[rows])]
        G = sp.vstack([-A[lower], A[upper]]).tocsc()
        h = np.concatenate([-l[lower], u[upper]])
        Aeq, beq = A[self.eq].tocsc(), l[self.eq]
        if self.dense:
            P, G, Aeq = P.toarray(), G.toarray(), Aeq.toarray()
        # the objective normalised so that the slack penalty is 10 (a constant factor: same minimiser, duals
        # rescaled below); see the module docstring on ProxQP
        c = self.objective_scale
        problem = qps.Problem(P * c, q * c, G, h, Aeq, beq, self.lb, self.ub)
        with warnings.catch_warnings():  # e.g. "warm-start values are not available for this solver"
            warnings.simplefilter("ignore")
            sol = qps.solve_problem(problem, solver=self.solver, initvals=x0, verbose=False, **self.settings)
        x = np.array(sol.x, dtype=float) if sol.x is not None else np.full(qp.n, np.nan)  # a copy we may write
        y = np.zeros(qp.m)   # only |y| of the dynamics rows is used (SQP's merit weight); no dual warm start
        if sol.y is not None and len(sol.y) == len(self.eq):
            y[self.eq] = np.asarray(sol.y, dtype=float) / c
        return bool(sol.found), x, y, -1

    def set_max_iter(self, n: int) -> None:  # pragma: no cover - used by tests on OSQP only
        raise NotImplementedError

    def restart(self) -> None:
        """Nothing persists between solves."""


# ----------------------------------------------------------------------------- controller
class ConvexMPC(Controller):
    """Linearised CEC: one sparse QP per step (RTI) or several (SQP), OSQP or a qpsolvers backend."""

    name = "osqp"
    options = {
        "sqp_iters": 1,          # QPs per step; 1 = real-time iteration
        "sqp_tol": 1e-6,         # SQP stops when the damped step's max |entry| is below this
        "backend": "osqp",       # "osqp": the direct OSQP path; else a qpsolvers solver name
        "slack_penalty": 1e4,    # exact-penalty weight per metre of violation (1e3 let a robot far behind
                                 # its reference buy a shortcut through an obstacle's margin: figure8.toml)
        "heading_reg": 1e-3,     # proximal weight on each heading (makes P positive definite)
        "v_floor": 0.05,         # stages with v^ below this get the heading->position Jacobian of v = v_floor
                                 # (0: exact); without it a stopped plan cannot steer (figure8.toml stalled)
        "eps_abs": None,         # OSQP tolerances; None: 1e-3 for RTI, 1e-6 for SQP
        "eps_rel": None,
        "max_iter": 4000,
        "polish": False,
        "check_termination": 5,
        "adaptive_rho_interval": 25,     # OSQP iterations between step-size updates (0: time-based, not reproducible)
        "adaptive_rho_tolerance": None,  # update rho when its estimate is this factor off; None: OSQP's 5 for
                                         # RTI, 20 for the tight solves (at 5, warm-started duals of the size of
                                         # slack_penalty made rho oscillate and OSQP hit max_iter, e.g. figure8)
        "scaling": 0,            # OSQP Ruiz passes; each matrix update redoes them (~30 us), no fewer iterations here
        "accept_inaccurate": True,   # trust OSQP's "solved inaccurate" (still range-checked)
        "bound_tol": 1e-2,       # controls/slacks further than this outside their bounds: rejected
        "cold_iters": 30,        # at most this many QPs per phase of a cold start (see _cold_start) and per
                                 # converged RTI step (see rti_step_limit); 0: a cold start is one plain QP
        "cold_tol": 1e-4,        # those stop when the damped step's max |entry| is below this (SQP: sqp_tol)
        "cold_eps": 1e-5,        # OSQP tolerances of those solves (RTI mode; SQP uses its own eps)
        "rti_step_limit": 0.4,   # RTI: a QP moving u_0 further than this from its nominal (beyond the
                                 # linearisation's reach) makes the step iterate to convergence; 0: never
    }

    def __init__(self, scenario: Scenario, **options: Any):
        super().__init__(scenario, **options)
        s = self.settings
        self.T = T = scenario.cost.horizon
        self.sqp_iters = int(s["sqp_iters"])
        if self.sqp_iters < 1:
            raise OptionError(f"{self.name}: sqp_iters must be >= 1, got {self.sqp_iters}")
        self.sqp_tol = float(s["sqp_tol"])
        self.qp = qp = LinearisedQP(scenario, T, slack_penalty=float(s["slack_penalty"]),
                                    heading_reg=float(s["heading_reg"]), v_floor=float(s["v_floor"]))
        self._windows: dict[int, ReferenceWindow] = {}
        self._period = int(getattr(scenario.reference, "period_steps", 0) or 0)
        for k in range(self._period or min(scenario.steps + 1, 2000)):
            self._window(k)
        # a first linearisation, so the solver is set up with realistic values (the pattern is fixed anyway)
        w0 = self._window(0)
        e0 = scenario.error(scenario.start, 0)
        E, U = feedforward_guess(scenario, e0, w0.ref)
        qp.linearise(e0, w0, E, U)
        default_eps = 1e-3 if self.sqp_iters == 1 else 1e-6
        eps_abs = default_eps if s["eps_abs"] is None else float(s["eps_abs"])
        eps_rel = default_eps if s["eps_rel"] is None else float(s["eps_rel"])
        self.cold_iters = int(s["cold_iters"])
        if self.cold_iters < 0:
            raise OptionError(f"{self.name}: cold_iters must be >= 0, got {self.cold_iters}")
        self.cold_tol = float(s["cold_tol"])
        self._rti_step_limit = float(s["rti_step_limit"])
        backend = str(s["backend"])
        if backend == "osqp":
            def osqp_backend(eps: float, rho_tolerance: float) -> _OSQPBackend:
                return _OSQPBackend(qp, {
                    "verbose": False, "warm_starting": True, "polishing": bool(s["polish"]),
                    "eps_abs": min(eps_abs, eps), "eps_rel": min(eps_rel, eps), "max_iter": int(s["max_iter"]),
                    "check_termination": int(s["check_termination"]), "scaling": int(s["scaling"]),
                    "check_dualgap": False,        # primal and dual residuals decide, as in OSQP 0.6
                    "adaptive_rho_interval": int(s["adaptive_rho_interval"]),
                    "adaptive_rho_tolerance": rho_tolerance,
                })
            rho_tol = s["adaptive_rho_tolerance"]
            tight_rho_tol = 20.0 if rho_tol is None else float(rho_tol)
            if self.sqp_iters > 1:
                self.backend: _OSQPBackend | _QpsolversBackend = osqp_backend(np.inf, tight_rho_tol)
                self._tight = self.backend
            else:
                self.backend = osqp_backend(np.inf, 5.0 if rho_tol is None else float(rho_tol))
                # cold starts and converged RTI steps: their own OSQP object (same arrays), set up for accuracy
                self._tight = osqp_backend(float(s["cold_eps"]), tight_rho_tol)
            self._trusted: set = {1, 2} if s["accept_inaccurate"] else {1}
        else:
            self.backend = self._tight = _QpsolversBackend(qp, backend, {})
            self._trusted = {True}
        tol = float(s["bound_tol"])
        self._bound_lo = np.concatenate([np.tile(self.u_min, T), np.zeros(qp.nS)]) - tol
        self._bound_hi = np.concatenate([np.tile(self.u_max, T), np.full(qp.nS, np.inf)]) + tol
        self._US = slice(qp.nE, qp.n)
        self.reset()

    # ------------------------------------------------------------------ state
    def reset(self) -> None:
        super().reset()
        self._z: np.ndarray | None = None   # last trusted primal solution (the next nominal, shifted)
        self._y: np.ndarray | None = None   # and its duals
        self.last_qp: tuple | None = None   # (e0, window, E^, U^, y^) of the last QP built, for tests

    def _window(self, k: int) -> ReferenceWindow:
        """``Scenario.reference_window(k, T+1)`` and its derived data, computed once per step index.

        A periodic reference repeats its windows, so they are keyed by ``k`` modulo the period.
        """
        key = k % self._period if self._period else k
        w = self._windows.get(key)
        if w is None:
            w = self._windows[key] = self.qp.window(self.scenario.reference_window(k, self.T + 1))
        return w

    def _guess(self, e0: np.ndarray, win: ReferenceWindow) -> tuple[np.ndarray, np.ndarray | None, bool]:
        """Nominal primal/dual: the shifted previous solution, else a feed-forward rollout."""
        qp = self.qp
        if self._z is None:
            E, U = feedforward_guess(self.scenario, e0, win.ref)
            return qp.pack(E, U), None, False
        z = self._z[qp.shift_x]
        reanchor_plan(z[:qp.nE].reshape(self.T + 1, 3), e0)
        return z, self._y[qp.shift_y], True

    def _usable(self, z: np.ndarray, y: np.ndarray) -> bool:
        """A QP iterate may be used (and warm-start the next) only if finite and within bounds."""
        zUS = z[self._US]
        # z.z + y.y is finite exactly when every entry is (or overflows: rejected too, rightly)
        return bool(math.isfinite(z @ z + y @ y)
                    and (zUS >= self._bound_lo).all() and (zUS <= self._bound_hi).all())

    # ------------------------------------------------------------------ the step
    def __call__(self, k: int, x: np.ndarray, max_step_ms: float | None = None) -> Decision:
        """As :meth:`Controller.__call__`; without a time limit, the base class's checks of ``u``
        are skipped, since :meth:`solve` only returns range-checked, clipped controls."""
        if max_step_ms is not None:
            return super().__call__(k, x, max_step_ms)
        try:
            return self.solve(k, np.asarray(x, dtype=float))
        except Exception as exc:  # a solver that raises must not end the run
            self._z = self._y = None
            return self.fallback_decision(f"error: {type(exc).__name__}: {exc}")

    def solve(self, k: int, x: np.ndarray) -> Decision:
        qp = self.qp
        win = self._window(k)
        e0 = x - win.ref[0]
        e0[2] = wrap_angle(e0[2])
        if not np.isfinite(e0).all():
            self._z = self._y = None
            return self.fallback_decision(f"non-finite state {x.tolist()}")
        z, y, shifted = self._guess(e0, win)
        if shifted:
            z1, y1, status, iters, n_qp, failure = self._sqp(e0, win, z, y, self.sqp_iters, self.sqp_tol, True,
                                                             self.backend)
            i = qp.nE   # u_0 = (z[i], z[i + 1]): the control applied now (scalar reads: this is the hot path)
            if (self.sqp_iters == 1 and failure is None and self._rti_step_limit
                    and max(abs(z1[i] - z[i]), abs(z1[i + 1] - z[i + 1])) > self._rti_step_limit):
                # the QP moved the control to apply far from the nominal, beyond where its linearisation
                # holds: iterate this step to convergence (from the same nominal, damped), as a cold start
                z2, y2, status2, it2, n2, fail2 = self._converge(e0, win, z, y, True)
                iters, n_qp = iters + it2, n_qp + n2
                if fail2 is None:
                    z1, y1, status = z2, y2, status2
            z, y = z1, y1
        else:
            z, y, status, iters, n_qp, failure = self._cold_start(e0, win, z)
        if failure is not None:
            self._z = self._y = None  # never warm-start from a rejected iterate
            return self.fallback_decision(failure, iterations=iters)
        E, U, S = qp.unpack(z)
        E[0] = e0                          # exact, where the solver met e_0 = e0 only to its tolerance
        np.minimum(U, self.u_max, out=U)   # within bound_tol already; make it exact
        np.maximum(U, self.u_min, out=U)
        self._z, self._y = z, y
        self._plan_u, self._plan_age = U, 0   # remember_plan, without its copy: U is ours alone
        return Decision(u=U[0].copy(), status=status, iterations=iters, plan=E + win.ref,
                        extras={"slack": float(S.sum()), "qp_solves": n_qp})

    def _sqp(self, e0: np.ndarray, win: ReferenceWindow, z: np.ndarray, y: np.ndarray | None, max_qps: int,
             tol: float, extend: bool, backend, obstacles: bool = True) -> tuple:
        """Up to ``max_qps`` QPs from the nominal ``z`` (one: RTI), each SQP step damped by the merit.

        ``extend``: ``z`` is a shifted plan, whose last state the first linearisation extends.
        Returns ``(z, y, status, OSQP iterations, QPs solved, failure)``; ``failure`` is the
        status to report when the first QP gave nothing usable, else ``None``.
        """
        qp = self.qp
        E, U, _ = qp.unpack(z)
        total_iters, mu, nu, status = 0, 1.0, 1.0, ""
        for it in range(max_qps):
            self.last_qp = (e0, win.ref, E, U, y)
            # a shifted plan repeats its last state: extend it by one nonlinear step instead
            qp.linearise(e0, win, E, U, extend_last=(it == 0 and extend), obstacles=obstacles, y=y)
            code, zq, yq, iters = backend.solve(z, y)
            total_iters += iters
            if code not in self._trusted and y is not None and backend.dual_warm_start:
                # a warm start can leave OSQP's adaptive step size oscillating (duals of the size of
                # slack_penalty); the same QP once more from the primal guess alone, rho restarted
                backend.restart()
                code, zq, yq, iters = backend.solve(z, None)
                total_iters += iters
            word = backend.status_words.get(code, str(code))
            if code not in self._trusted or not self._usable(zq, yq):
                if it > 0:
                    # a later SQP iteration failed: keep the last accepted iterate (it came from trusted QPs)
                    return z, y, f"{status}; stopped at QP {it + 1}: {word}", total_iters, it, None
                if code not in self._trusted:
                    return z, y, word, total_iters, 1, word
                return z, y, word, total_iters, 1, f"{word}: rejected iterate (non-finite or out of bounds)"
            status = word
            if max_qps == 1:
                return zq, yq, status, total_iters, 1, None
            # SQP: damp the step by backtracking on the L1 merit function
            # penalty weights just above the QP's multipliers (a weight far above them, e.g. slack_penalty,
            # makes the merit reject good steps: the Maratos effect)
            d = zq - z
            mu = max(mu, 2.0 * float(np.abs(yq[:qp.nE]).max()))
            nu = min(qp.slack_penalty, max(nu, 2.0 * float(np.abs(yq[qp.nE:qp.r_u]).max())))
            phi0 = qp.merit(e0, win, z, mu, nu, obstacles)
            alpha = 1.0
            while alpha > 1.0 / 64 and qp.merit(e0, win, z + alpha * d, mu, nu, obstacles) > phi0:
                alpha *= 0.5
            z = z + alpha * d
            y = yq
            E, U, _ = qp.unpack(z)
            if alpha * float(np.abs(d[:qp.nE + qp.nU]).max()) <= tol:
                break
        return z, y, status, total_iters, it + 1, None

    def _cold_start(self, e0: np.ndarray, win: ReferenceWindow, z: np.ndarray) -> tuple:
        """The first step, or the first after a failure: SQP from the feed-forward rollout, in two phases.

        The rollout (:func:`~mpc.controllers.nlp.feedforward_guess`) ignores the obstacles and
        may run through one; tangent half-spaces at nominal points deep inside a disc then pick
        their sides by accident (default scenario, T >= 20: it passes the centre of the disc at
        (1, 2) and the half-spaces send the plan over its top, a local optimum 3-4x as costly as
        IPOPT's, which the closed loop then follows for ~20 steps).  So: (1) SQP on the QP without
        its obstacle rows, so that the cost, not the guess, decides where the plan goes; (2) SQP
        with the half-spaces at that plan, to convergence even in RTI mode.  Each phase stops at
        ``cold_tol`` or after ``cold_iters`` QPs, solved by the accurate OSQP object (its ``rho``
        restarted, so a cold start does not depend on what ran before).  Should phase 2 give
        nothing, the plain QP at the rollout is the answer, as with ``cold_iters = 0``.
        """
        for backend in {id(self.backend): self.backend, id(self._tight): self._tight}.values():
            backend.restart()
        if self.cold_iters:
            zc, yc, iters, n_qp = z, None, 0, 0
            if self.qp.n_obs:
                z1, y1, _, iters, n_qp, failure = self._converge(e0, win, z, None, False, obstacles=False)
                if failure is None:
                    zc, yc = z1, y1
            zc, yc, status, it2, n2, failure = self._converge(e0, win, zc, yc, False)
            if failure is None:
                return zc, yc, status, iters + it2, n_qp + n2, None
        return self._sqp(e0, win, z, None, self.sqp_iters, self.sqp_tol, False, self.backend)

    def _converge(self, e0: np.ndarray, win: ReferenceWindow, z: np.ndarray, y: np.ndarray | None,
                  extend: bool, obstacles: bool = True) -> tuple:
        """SQP to ``cold_tol`` (at most ``cold_iters`` QPs, or ``sqp_iters`` if more) on the accurate solver."""
        n = max(self.cold_iters, self.sqp_iters)
        tol = min(self.cold_tol, self.sqp_tol) if self.sqp_iters > 1 else self.cold_tol
        return self._sqp(e0, win, z, y, n, tol, extend, self._tight, obstacles)
