"""The linearised QP of :mod:`mpc.controllers.qp`, written out in cvxpy: readable, slow, independent.

The tests' reference for the hand-built sparse matrices.  It starts from the same
ingredients (:func:`~mpc.dynamics.error_step`, :func:`~mpc.dynamics.unicycle_jacobians`,
the :class:`~mpc.cost.TrackingCost` residuals and their Jacobians,
:func:`~mpc.geometry.tangent_halfspaces`) but states the problem stage by stage in
plain algebra, with no index arrays, no CSC patterns and no OSQP form::

    min  sum_t gamma^t ||rho^_t + J_t ((e_t, u_t) - (e^_t, u^_t))||^2
         + gamma^T ||rho^_T + J_T (e_T - e^_T)||^2
         + heading_reg * sum_t (e_theta,t - e^_theta,t)^2 + slack_penalty * sum S
         + sum_t c_t e_theta,t
    s.t. e_0 = e0,  e_{t+1} = F_t + A_t (e_t - e^_t) + B_t (u_t - u^_t)
         u_min <= u_t <= u_max,  S >= 0
         a_{t,i} . (p~_t + r_t) + s_{t,i} >= b_{t,i}                       t = 1..T
         xmin + m <= p~_t,x + r_t,x + s_{t,box},  p~_t,x + r_t,x - s_{t,box} <= xmax - m   (and y)

where a stage with ``v^_t < v_floor`` has ``A_t`` taken at ``v = v_floor`` (its heading column) and
``c_t = (A_t - A_t^exact)[:2, 2] . y_{t+1}`` (``y_{t+1}``: the dual estimate of the dynamics rows
of ``e_{t+1}``, OSQP's sign convention; ``c = 0`` without one).
"""
from __future__ import annotations

import cvxpy as cp
import numpy as np

from ..cost import TrackingCost
from ..dynamics import error_step, unicycle_jacobians
from ..geometry import tangent_halfspaces
from ..scenario import Scenario


def linearised_qp(scenario: Scenario, e0: np.ndarray, window: np.ndarray, E_nom: np.ndarray, U_nom: np.ndarray,
                  *, slack_penalty: float = 1e4, heading_reg: float = 1e-3, v_floor: float = 0.05,
                  y: np.ndarray | None = None) -> tuple[cp.Problem, cp.Variable, cp.Variable, cp.Variable]:
    """The QP around the nominal ``(E_nom (T+1, 3), U_nom (T, 2))``; returns ``(problem, E, U, S)``."""
    T = len(U_nom)
    cost = TrackingCost.from_weights(scenario.cost)
    gamma, dt, m = scenario.cost.gamma, scenario.dt, scenario.safety_margin
    n_obs = len(scenario.obstacles)
    E = cp.Variable((T + 1, 3))
    U = cp.Variable((T, 2))
    S = cp.Variable((T, n_obs + 1))
    xmin, xmax, ymin, ymax = scenario.limits.workspace
    lim = scenario.limits
    constraints = [E[0] == e0, S >= 0]
    objective = slack_penalty * cp.sum(S)
    for t in range(T):
        e_hat, u_hat = E_nom[t], U_nom[t]
        # dynamics, first order around the nominal
        F = error_step(e_hat, u_hat, window[t], window[t + 1], dt)
        A, B = unicycle_jacobians(e_hat + window[t], u_hat, dt)
        if u_hat[0] < v_floor:
            A_exact = A
            A, _ = unicycle_jacobians(e_hat + window[t], np.array([v_floor, u_hat[1]]), dt)
            if y is not None:
                objective += ((A - A_exact)[:2, 2] @ y[3 * (t + 1):3 * (t + 1) + 2]) * E[t, 2]
        constraints.append(E[t + 1] == F + A @ (E[t] - e_hat) + B @ (U[t] - u_hat))
        constraints += [U[t] >= lim.u_min, U[t] <= lim.u_max]
        # stage cost, Gauss-Newton
        rho = cost.stage_residual(e_hat, u_hat)
        J = cost.stage_residual_jacobian(e_hat)
        dz = cp.hstack([E[t] - e_hat, U[t] - u_hat])
        objective += gamma ** t * cp.sum_squares(rho + J @ dz)
        # obstacles and workspace at the next position
        p = E[t + 1, :2] + window[t + 1, :2]
        p_hat = E_nom[t + 1, :2] + window[t + 1, :2]
        if n_obs:
            heading = E_nom[t + 1, 2] + window[t + 1, 2]
            a, b = tangent_halfspaces(p_hat[None], scenario.obstacle_centers, scenario.obstacle_radii + m,
                                      np.array([[np.cos(heading), np.sin(heading)]]))
            for i in range(n_obs):
                constraints.append(a[0, i] @ p + S[t, i] >= b[0, i])
        s_box = S[t, n_obs]
        constraints += [p[0] + s_box >= xmin + m, p[0] - s_box <= xmax - m,
                        p[1] + s_box >= ymin + m, p[1] - s_box <= ymax - m]
    rho_T = cost.terminal_residual(E_nom[T])
    J_T = cost.terminal_residual_jacobian(E_nom[T])
    objective += gamma ** T * cp.sum_squares(rho_T + J_T @ (E[T] - E_nom[T]))
    objective += heading_reg * cp.sum_squares(E[:, 2] - E_nom[:, 2])
    return cp.Problem(cp.Minimize(objective), constraints), E, U, S


def solve_linearised_qp(scenario: Scenario, e0: np.ndarray, window: np.ndarray, E_nom: np.ndarray,
                        U_nom: np.ndarray, *, slack_penalty: float = 1e4, heading_reg: float = 1e-3,
                        v_floor: float = 0.05, y: np.ndarray | None = None,
                        solver: str = "CLARABEL") -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    """Solve :func:`linearised_qp`; returns ``(E, U, S, objective)`` (objective includes constants)."""
    problem, E, U, S = linearised_qp(scenario, e0, window, E_nom, U_nom,
                                     slack_penalty=slack_penalty, heading_reg=heading_reg, v_floor=v_floor, y=y)
    problem.solve(solver=solver)
    if problem.status not in ("optimal", "optimal_inaccurate"):
        raise RuntimeError(f"cvxpy: {problem.status}")
    return E.value, U.value, S.value, float(problem.value)
