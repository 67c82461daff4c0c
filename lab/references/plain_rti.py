"""A plain, hand-written real-time iteration of the convex CEC's QP: the reference for ``osqp``'s step time.

:class:`PlainRTI` solves the same linearised QP as :class:`mpc.controllers.qp.ConvexMPC` in RTI
mode, written the way a user would write it from the problem statement, with none of the
project's machinery (no chance constraints, no candidate plans, no converged re-solves, no
stopped-stage correction, no budgets, no deadline):

* variables ``z = (E, U, S)``: the errors ``e_0..e_T``, the controls ``u_0..u_{T-1}`` and the
  slacks ``s_1..s_T`` (one per disc and one for the box, per stage);
* the dynamics linearised around the previous solution shifted by one step (its last stage
  extended by one nonlinear step, its first state the measured error);
* the Gauss-Newton model of :class:`mpc.cost.TrackingCost` (its residuals and Jacobians), with
  the same small proximal term on the headings (``heading_reg``) that makes ``P`` definite;
* each disc (radius plus the fixed ``safety_margin``) replaced by the half-space tangent at the
  nominal point's projection; the workspace box shrunk by the margin; L1 slacks at
  ``slack_penalty`` per metre;
* one OSQP object set up once; each step rewrites the matrices' values in place (the COO
  entries in a fixed order, permuted into CSC once), calls ``OSQP.update`` and warm-starts
  primal and dual from the shifted solution; OSQP settings as ``ConvexMPC``'s RTI (eps 1e-3).
  ``direct=True`` instead drives the extension object behind osqp 1.x's wrapper
  (``OSQP._solver``), as :class:`mpc.controllers.qp.backends.OSQPBackend` does: the same solve
  without the wrapper's per-call copies and result namespace (to tell that cost apart);
* a cold first step (and the first after a failed solve): ``cold_iters`` undamped SQP iterations
  from the reference's feed-forward controls.

The reference windows are computed once per step index (modulo the period), up front, as
``ConvexMPC`` does (sampling the reference is not the QP's work).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import scipy.sparse as sp

from mpc.controllers.base import Controller, Decision, Failure
from mpc.controllers.warmstart import feedforward_guess, reanchor_plan, shift_plan, window_error
from mpc.dynamics import error_step, unicycle_jacobians
from mpc.scenario import Scenario

INF = 1e30  # OSQP's infinity

#: ConvexMPC's RTI settings of OSQP (mpc.controllers.qp.controller, sqp_iters = 1)
OSQP_SETTINGS: dict[str, Any] = {
    "verbose": False,
    "warm_starting": True,
    "polishing": False,
    "eps_abs": 1e-3,
    "eps_rel": 1e-3,
    "max_iter": 4000,
    "check_termination": 5,
    "scaling": 0,
    "check_dualgap": False,
    "adaptive_rho_interval": 25,
    "adaptive_rho_tolerance": 5.0,
}


def _csc_order(rows: np.ndarray, cols: np.ndarray, shape: tuple[int, int]) -> tuple[sp.csc_matrix, np.ndarray]:
    """The CSC matrix of a fixed COO pattern and ``order``: ``csc.data = coo_values[order]``."""
    M = sp.csc_matrix((np.arange(1.0, rows.size + 1.0), (rows, cols)), shape=shape)
    M.sort_indices()
    order = M.data.astype(np.intp) - 1
    return M, order


class PlainRTI(Controller):
    """The convex CEC's QP as one hand-written OSQP solve per step (see the module docstring)."""

    name = "plain-rti"

    def __init__(
        self,
        scenario: Scenario,
        *,
        cold_iters: int = 5,
        slack_penalty: float = 1e4,
        heading_reg: float = 1e-3,
        direct: bool = False,
    ):
        super().__init__(scenario)
        self.direct = direct
        sc = scenario
        self.T = T = sc.cost.horizon
        self.cold_iters, self.slack_penalty = cold_iters, slack_penalty
        self.centers, self.radii = sc.obstacle_centers, sc.obstacle_radii + sc.safety_margin
        self.no = no = len(sc.obstacles)
        ns = no + 1
        self.nE, self.nU, self.nS = nE, nU, nS = 3 * (T + 1), 2 * T, ns * T
        self.n = n = nE + nU + nS
        iE = np.arange(nE).reshape(T + 1, 3)
        iU = nE + np.arange(nU).reshape(T, 2)
        iS = nE + nU + np.arange(nS).reshape(T, ns)

        # P (upper triangle): the stage blocks over (e_t, u_t), the terminal block over e_T
        rng = np.random.default_rng(0)
        Js = self.cost.stage_residual_jacobian(rng.normal(size=3))
        self.hs = np.nonzero(np.triu(Js.T @ Js != 0) | np.eye(5, dtype=bool))
        Jt = self.cost.terminal_residual_jacobian(rng.normal(size=3))
        self.ht = np.nonzero(np.triu(Jt.T @ Jt != 0) | np.eye(3, dtype=bool))
        stage_vars = np.concatenate([iE[:-1], iU], axis=1)  # (T, 5)
        p_rows = np.concatenate([stage_vars[:, self.hs[0]].ravel(), iE[T][self.ht[0]]])
        p_cols = np.concatenate([stage_vars[:, self.hs[1]].ravel(), iE[T][self.ht[1]]])
        self.P, self.P_order = _csc_order(p_rows, p_cols, (n, n))

        # A: e_0 and the dynamics, the half-spaces, the box, the control bounds, S >= 0
        Aj, Bj = unicycle_jacobians(rng.normal(size=3), rng.uniform(0.1, 1.0, size=2), sc.dt)
        self.a_pat, self.b_pat = np.nonzero(Aj), np.nonzero(Bj)
        dyn = np.arange(nE).reshape(T + 1, 3)
        self.r_obs = nE
        self.r_box = self.r_obs + T * no
        self.r_u = self.r_box + 4 * T
        self.r_s = self.r_u + nU
        self.m = m = self.r_s + nS
        obs = self.r_obs + np.arange(T * no).reshape(T, no)
        box = self.r_box + np.arange(4 * T).reshape(T, 4)
        parts = [  # (rows, cols, values): COO blocks in a fixed order; values None change every step
            (dyn, iE, np.ones((T + 1, 3))),  # e_{t+1} (and e_0)
            (dyn[1:][:, self.a_pat[0]], iE[:-1][:, self.a_pat[1]], None),  # -A_t e_t
            (dyn[1:][:, self.b_pat[0]], iU[:, self.b_pat[1]], None),  # -B_t u_t
            (np.repeat(obs[:, :, None], 2, axis=2), np.broadcast_to(iE[1:, None, :2], (T, no, 2)), None),  # a . p~
            (obs, iS[:, :no], np.ones((T, no))),  # + s_{t,i}
            (box, iE[1:][:, [0, 0, 1, 1]], np.ones((T, 4))),  # the box faces
            (box, np.repeat(iS[:, no:], 4, axis=1), np.tile([1.0, -1.0, 1.0, -1.0], (T, 1))),
            (self.r_u + np.arange(nU), iU.ravel(), np.ones(nU)),
            (self.r_s + np.arange(nS), iS.ravel(), np.ones(nS)),
        ]
        sizes = [np.size(r) for r, _, _ in parts]
        starts = np.concatenate([[0], np.cumsum(sizes)])
        self.A_vals = np.concatenate(
            [np.zeros(s) if v is None else np.ravel(v) for (_, _, v), s in zip(parts, sizes, strict=True)]
        )
        self.sl_A, self.sl_B, self.sl_a = (slice(starts[i], starts[i + 1]) for i in (1, 2, 3))
        a_rows = np.concatenate([np.ravel(r) for r, _, _ in parts])
        a_cols = np.concatenate([np.ravel(c) for _, c, _ in parts])
        self.A, self.A_order = _csc_order(a_rows, a_cols, (m, n))
        self.A.data[:] = self.A_vals[self.A_order]

        # the vectors: constant parts once
        self.q = np.zeros(n)
        self.q[nE + nU :] = slack_penalty
        self.l, self.u = np.zeros(m), np.zeros(m)
        self.u[self.r_obs : self.r_box] = INF
        xmin, xmax, ymin, ymax = sc.limits.workspace
        mg = sc.safety_margin
        self.box_lo, self.box_hi = np.array([xmin + mg, ymin + mg]), np.array([xmax - mg, ymax - mg])
        self.l[self.r_u : self.r_s], self.u[self.r_u : self.r_s] = np.tile(self.u_min, T), np.tile(self.u_max, T)
        self.u[self.r_s :] = INF
        self.gamma2 = 2.0 * sc.cost.gamma ** np.arange(T + 1)
        self.heading_reg = heading_reg
        # the views a step writes through
        self.l_dyn, self.u_dyn = self.l[:nE].reshape(T + 1, 3), self.u[:nE].reshape(T + 1, 3)
        self.l_obs = self.l[self.r_obs : self.r_box].reshape(T, no)
        self.l_box, self.u_box = self.l[self.r_box : self.r_u], self.u[self.r_box : self.r_u]
        self.q_E, self.q_U = self.q[:nE].reshape(T + 1, 3), self.q[nE : nE + nU].reshape(T, 2)
        self.v_A = self.A_vals[self.sl_A].reshape(T, -1)
        self.v_B = self.A_vals[self.sl_B].reshape(T, -1)
        self.v_a = self.A_vals[self.sl_a].reshape(T, no, 2)
        self.n_hs = T * len(self.hs[0])
        self.P_vals = np.zeros(self.n_hs + len(self.ht[0]))

        # warm starts: stage t + 1 becomes stage t (the last repeated), for the variables and the rows
        self.shift_x = np.concatenate([shift_plan(i).ravel() for i in (iE, iU, iS)])
        u_rows, s_rows = self.r_u + np.arange(nU).reshape(T, 2), self.r_s + np.arange(nS).reshape(T, ns)
        self.shift_y = np.concatenate([shift_plan(r).ravel() for r in (dyn, obs, box, u_rows, s_rows)])
        self._windows: dict[int, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}
        self._period = int(getattr(sc.reference, "period_steps", 0) or 0)
        for k in range(self._period or min(sc.steps + 1, 2000)):  # up front, as ConvexMPC does
            self.window(k)
        self.solver: Any = None
        self.reset()

    # ------------------------------------------------------------------ the QP around a nominal
    def window(self, k: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The reference window ``r_k..r_{k+T}`` (heading unwrapped) and the box rows' bounds around it.

        Computed once per ``k`` (``k`` modulo the period of a periodic reference).

        Parameters
        ----------
        k : int
            The step.

        Returns
        -------
        tuple of numpy.ndarray
            The window ``(T+1, 3)`` and the box rows' lower and upper bounds ``(4 T,)``.
        """
        k = k % self._period if self._period else k
        w = self._windows.get(k)
        if w is None:
            ref = self.scenario.reference_window(k, self.T + 1)
            lo, hi = np.full((self.T, 4), -INF), np.full((self.T, 4), INF)
            lo[:, [0, 2]] = self.box_lo - ref[1:, :2]
            hi[:, [1, 3]] = self.box_hi - ref[1:, :2]
            w = self._windows[k] = (ref, lo.ravel(), hi.ravel())
        return w

    def fill(self, e0: np.ndarray, window: tuple, E: np.ndarray, U: np.ndarray) -> None:
        """Rewrite ``P``, ``q``, ``A``, ``l``, ``u`` for the QP around the nominal ``(E, U)``.

        Parameters
        ----------
        e0 : numpy.ndarray
            The measured error.
        window : tuple
            :meth:`window`'s result for the step.
        E, U : numpy.ndarray
            The nominal errors ``(T+1, 3)`` and controls ``(T, 2)``.
        """
        win, box_l, box_u = window
        cost, Et = self.cost, E[:-1]
        # dynamics: e_{t+1} - A_t e_t - B_t u_t = f(e^_t + r_t, u^_t) - r_{t+1} - A_t e^_t - B_t u^_t
        Aj, Bj = unicycle_jacobians(Et + win[:-1], U, self.scenario.dt)
        c = error_step(Et, U, win[:-1], win[1:], self.scenario.dt)
        c -= (Aj @ Et[:, :, None])[:, :, 0] + (Bj @ U[:, :, None])[:, :, 0]
        self.l_dyn[0], self.l_dyn[1:] = e0, c
        self.u_dyn[:] = self.l_dyn
        np.negative(Aj[:, self.a_pat[0], self.a_pat[1]], out=self.v_A)
        np.negative(Bj[:, self.b_pat[0], self.b_pat[1]], out=self.v_B)
        # obstacles: the tangent half-space a . p >= a . c + R at the projection of p^_t, t = 1..T
        if self.no:
            d = (E[1:, None, :2] + win[1:, None, :2]) - self.centers
            a = d / np.maximum(np.sqrt((d * d).sum(-1, keepdims=True)), 1e-9)
            self.v_a[:] = a
            self.l_obs[:] = (a * (self.centers - win[1:, None, :2])).sum(-1) + self.radii
        # the box (shrunk by the margin) around the reference
        self.l_box[:], self.u_box[:] = box_l, box_u
        self.A.data[:] = self.A_vals[self.A_order]
        # cost, Gauss-Newton: H = 2 gamma^t J'J (+ the heading's proximal term), g = 2 gamma^t J' rho - H z^
        J = cost.stage_residual_jacobian(Et)
        JT = J.transpose(0, 2, 1)
        H = JT @ J
        H *= self.gamma2[:-1, None, None]
        H[:, 2, 2] += 2.0 * self.heading_reg
        g = (JT @ cost.stage_residual(Et, U)[:, :, None])[:, :, 0] * self.gamma2[:-1, None]
        g -= (H[:, :, :3] @ Et[:, :, None] + H[:, :, 3:] @ U[:, :, None])[:, :, 0]
        Jn = cost.terminal_residual_jacobian(E[-1])
        HT = self.gamma2[-1] * Jn.T @ Jn
        HT[2, 2] += 2.0 * self.heading_reg
        self.q_E[:-1], self.q_U[:] = g[:, :3], g[:, 3:]
        self.q_E[-1] = self.gamma2[-1] * Jn.T @ cost.terminal_residual(E[-1]) - HT @ E[-1]
        self.P_vals[: self.n_hs] = H[:, self.hs[0], self.hs[1]].ravel()
        self.P_vals[self.n_hs :] = HT[self.ht]
        self.P.data[:] = self.P_vals[self.P_order]

    def qp_solve(self, z0: np.ndarray, y0: np.ndarray | None) -> tuple[bool, np.ndarray, np.ndarray]:
        """One OSQP solve of the current values, warm-started.

        Parameters
        ----------
        z0 : numpy.ndarray
            The primal warm start.
        y0 : numpy.ndarray or None
            The dual warm start (None: zeros).

        Returns
        -------
        tuple
            ``(trusted, z, y)``: whether OSQP solved it (accurately or not) to finite values, primal, duals.
        """
        y0 = np.zeros(self.m) if y0 is None else y0
        if self.direct:
            ext = self.solver._solver
            ext.update_data_vec(q=self.q, l=self.l, u=self.u)
            ext.update_data_mat(P_x=self.P.data, P_i=None, A_x=self.A.data, A_i=None)
            ext.warm_start(z0, y0)
            ext.solve()
            status, x, y = int(ext.info.status_val), ext.solution.x, ext.solution.y
        else:
            s = self.solver
            s.update(q=self.q, l=self.l, u=self.u, Px=self.P.data, Ax=self.A.data)
            s.warm_start(x=z0, y=y0)
            res = s.solve(raise_error=False)
            status, x, y = res.info.status_val, res.x, res.y
        ok = status in (1, 2) and np.isfinite(x).all()  # solved, solved inaccurate
        return bool(ok), np.array(x), np.array(y)

    # ------------------------------------------------------------------ the controller
    def reset(self) -> None:
        """Forget the last solution and set OSQP up afresh (as ``ConvexMPC.reset`` does)."""
        super().reset()
        import osqp

        self._z: np.ndarray | None = None
        self._y: np.ndarray | None = None
        w0 = self.window(0)
        e0 = window_error(self.scenario.start, w0[0])
        self.fill(e0, w0, *feedforward_guess(self.scenario, e0, w0[0]))
        self.solver = osqp.OSQP()
        self.solver.setup(self.P, self.q, self.A, self.l, self.u, **OSQP_SETTINGS)

    def solve(self, k: int, x: np.ndarray) -> Decision:
        """One RTI step (or the cold start's SQP iterations).

        Parameters
        ----------
        k : int
            The step.
        x : numpy.ndarray
            The measured state.

        Returns
        -------
        Decision
            The first control of the plan, or the fallback when OSQP did not solve.
        """
        nE, nU, T = self.nE, self.nU, self.T
        window = self.window(k)
        win = window[0]
        e0 = window_error(x, win)
        if self._z is None or self._y is None:  # cold: a few SQP iterations from the feed-forward guess
            E, U = feedforward_guess(self.scenario, e0, win)
            z, y, ok = np.concatenate([E.ravel(), U.ravel(), np.zeros(self.nS)]), None, False
            for _ in range(self.cold_iters):
                self.fill(e0, window, E, U)
                good, zi, yi = self.qp_solve(z, y)
                if not good:
                    break
                z, y, ok = zi, yi, True
                E, U = z[:nE].reshape(T + 1, 3).copy(), z[nE : nE + nU].reshape(T, 2).copy()
        else:
            z, y = self._z[self.shift_x], self._y[self.shift_y]
            E, U = z[:nE].reshape(T + 1, 3), z[nE : nE + nU].reshape(T, 2)
            reanchor_plan(E, e0)
            E[-1] = error_step(E[-2], U[-1], win[-2], win[-1], self.scenario.dt)  # extend the shifted plan
            self.fill(e0, window, E, U)
            ok, z, y = self.qp_solve(z, y)
        if not ok:
            self._z = self._y = None
            return self.fallback_decision(Failure.SOLVER, "osqp: not solved")
        self._z, self._y = z, y
        U = np.clip(z[nE : nE + nU].reshape(T, 2), self.u_min, self.u_max)
        self.remember_plan(U)
        return Decision(u=U[0].copy(), status="solved", plan=z[:nE].reshape(T + 1, 3) + win)
