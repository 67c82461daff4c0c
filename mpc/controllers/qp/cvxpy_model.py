"""The convex CEC's QP written out in cvxpy: readable algebra, compiled once, re-solved each step.

The same problem as :mod:`mpc.controllers.qp.layout`, stated in plain algebra on the
variables ``E (T+1, 3)``, ``U (T, 2)``, ``S (T, n_obs + 1)`` with no index arrays, no CSC
patterns and no OSQP form.  Everything that depends on the nominal plan ``(E^, U^)`` and the
reference window is a :class:`cvxpy.Parameter`, so the problem is DPP: cvxpy compiles it once
and each step only writes parameter values (:meth:`ParametricQP.set_nominal`).  It starts from
the same ingredients (:func:`~mpc.dynamics.error_step`, :func:`~mpc.dynamics.unicycle_jacobians`,
the :class:`~mpc.cost.TrackingCost` residuals and their Jacobians,
:func:`~mpc.geometry.tangent_halfspaces`)::

    min  sum_t gamma^t ||c_t + J_t (e_t, u_t)||^2 + gamma^T ||c_T + J_T e_T||^2
         + heading_reg * sum_t (e_theta,t - e^_theta,t)^2 + slack_penalty * sum S + sum_t k_t e_theta,t
    s.t. e_0 = e0,   e_{t+1} = d_t + A_t e_t + B_t u_t
         u_min <= u_t <= u_max,   S >= 0
         a_{t,i} . p~_t + s_{t,i} >= b_{t,i} - a_{t,i} . r_t                    t = 1..T
         xmin + m <= p~_t,x + r_t,x + s_{t,box},  p~_t,x + r_t,x - s_{t,box} <= xmax - m   (and y)

with, at the nominal, ``c_t = rho^_t - J_t (e^_t, u^_t)`` (Gauss-Newton), ``d_t = f(e^_t + r_t, u^_t)
- r_{t+1} - A_t e^_t - B_t u^_t``, ``a, b`` the tangent half-spaces, and stopped stages
(``v^_t < v_floor``) given ``A_t`` at ``v = v_floor`` and ``k_t = (A_t - A_t^exact)[:2, 2] . y_{t+1}``
(``y_{t+1}``: the dual estimate of the dynamics rows of ``e_{t+1}``, OSQP's sign convention;
``k = 0`` without one).  Chance constraints (``margins``: :class:`~mpc.controllers.chance.StageMargins`)
add ``margins.discs[t-1, i]`` to ``b_{t,i}`` and move the x (y) faces of stage ``t`` in by
``margins.box[t-1, 0]`` (``[t-1, 1]``): values of the same Parameters, so the problem stays DPP.
With more discs than ``disc_slots``, stage ``t`` has ``disc_slots`` rows, for the discs nearest ``p^_t``
(:func:`~mpc.geometry.nearest_slots` of :func:`~mpc.geometry.disc_distances`).  Moving agents
(``agents``: :class:`~mpc.controllers.agents.AgentStages`) add per slot ``j`` and stage ``t``, with the
slacks ``sigma_tj``, ``sigma'_tj`` (``Sa``) at ``agent_penalty``, at the stages ``t = 1..agent_stages``::

    a_tj . (p~_t + r_t) + sigma_tj >= a_tj . c_tj + R_tj                                     t = 1..T
    a'_tj . (p~_{t-1} + p~_t + r_{t-1} + r_t) / 2 + sigma'_tj >= a'_tj . c'_tj + R'_tj      (midpoints)

``a = (p^ - c) / ||p^ - c||`` at the nominal point (its segment's midpoint for ``a'``); an unused slot has
``a = 0`` and a right-hand side far below any value.

It serves three purposes: the tests' independent reference for the hand-built matrices
(:func:`solve_linearised_qp`); the registered solver ``cvxpy`` (``--solver cvxpy``: the
convex CEC with this model as its QP solver); and the place to prototype an extra convex
constraint: add it in :meth:`ParametricQP.extra_constraints` (on ``self.E``, ``self.U``,
``self.S``, with Parameters for anything that changes per step) and run ``--solver cvxpy``.
"""

from __future__ import annotations

from typing import Any

import cvxpy as cp
import numpy as np

from ...cost import TrackingCost
from ...dynamics import error_step, unicycle_jacobians
from ...geometry import disc_distances, nearest_slots, stage_halfspaces, tangent_halfspaces
from ...scenario import Scenario
from ..agents import AgentStages
from ..chance import StageMargins

#: the right-hand side of an unused agent row (its normal is 0): never binding
UNUSED = -1e6


def _matrix_parameter(rows: int, cols: int, T: int) -> list[list[cp.Parameter]]:
    """A stage-varying ``rows x cols`` matrix, one length-``T`` Parameter per entry (so products stay DPP)."""
    return [[cp.Parameter(T) for _ in range(cols)] for _ in range(rows)]


def _times(M: list[list[cp.Parameter]], columns: list[Any]) -> list[Any]:
    """Rows of ``M_t x_t`` for every stage at once, ``x_t``'s entries given as length-``T`` columns."""
    return [sum(cp.multiply(m, x) for m, x in zip(row, columns, strict=True)) for row in M]


class ParametricQP:
    """The linearised QP with the nominal's data as Parameters (see the module docstring)."""

    def __init__(
        self,
        scenario: Scenario,
        T: int,
        *,
        slack_penalty: float = 1e4,
        heading_reg: float = 1e-3,
        v_floor: float = 0.05,
        disc_slots: int = 0,
        agent_slots: int = 0,
        agent_stages: int = 0,
        agent_midpoints: bool = True,
        agent_penalty: float = 1e3,
    ):
        self.scenario, self.T = scenario, T
        self.cost = TrackingCost.from_weights(scenario.cost)
        self.slack_penalty, self.heading_reg, self.v_floor = float(slack_penalty), float(heading_reg), float(v_floor)
        n_discs = len(scenario.obstacles)
        self.n_obs = n_obs = min(n_discs, disc_slots) if disc_slots else n_discs  # rows per stage
        self.slotted = n_obs < n_discs
        self.K = K = int(agent_slots)
        self.Ra = Ra = min(int(agent_stages) or T, T) if K else 0  # the stages with agent rows
        self.agent_midpoints = bool(agent_midpoints) and K > 0
        gamma, m, lim = scenario.cost.gamma, scenario.safety_margin, scenario.limits
        self.E = E = cp.Variable((T + 1, 3), name="E")
        self.U = U = cp.Variable((T, 2), name="U")
        self.S = S = cp.Variable((T, n_obs + 1), name="S")
        #: the agents' slacks: per agent stage, its stage rows' then its midpoint rows'
        self.Sa = cp.Variable((Ra, K * (2 if self.agent_midpoints else 1)), name="Sa") if K else None

        # ---- the nominal's data
        self.e0 = cp.Parameter(3, name="e0")
        self.A = _matrix_parameter(3, 3, T)
        self.B = _matrix_parameter(3, 2, T)
        self.d = cp.Parameter((T, 3), name="d")
        self.J = _matrix_parameter(5, 5, T)
        self.c = cp.Parameter((T, 5), name="c")
        self.J_T = cp.Parameter((3, 3), name="J_T")
        self.c_T = cp.Parameter(3, name="c_T")
        self.heading_nominal = cp.Parameter(T + 1, name="heading_nominal")
        self.heading_correction = cp.Parameter(T, name="heading_correction")
        shape = (T, max(n_obs, 1))  # (a parameter may not be empty; unused without obstacles)
        self.normal_x = cp.Parameter(shape, name="normal_x")
        self.normal_y = cp.Parameter(shape, name="normal_y")
        self.offset = cp.Parameter(shape, name="offset")
        self.box = cp.Parameter((T, 4), name="box")  # x_lo, x_hi, y_lo, y_hi of p~ (shrunk box minus reference)
        self._workspace = np.array(lim.workspace) + np.array([m, -m, m, -m])

        # ---- cost
        e_cols = [E[:-1, j] for j in range(3)]
        z_cols = e_cols + [U[:, j] for j in range(2)]
        weights = gamma ** np.arange(T)
        residuals = [self.c[:, k] + r for k, r in enumerate(_times(self.J, z_cols))]
        objective = sum(cp.sum(cp.multiply(weights, cp.square(r))) for r in residuals)
        objective += gamma**T * cp.sum_squares(self.c_T + self.J_T @ E[T])
        objective += self.heading_reg * cp.sum_squares(E[:, 2] - self.heading_nominal)
        objective += self.slack_penalty * cp.sum(S)
        if self.Sa is not None:  # the agents' slacks at their own penalty
            objective += float(agent_penalty) * cp.sum(self.Sa)
        objective += self.heading_correction @ E[:-1, 2]
        self.objective = cp.Minimize(objective)

        # ---- constraints
        self.initial = E[0] == self.e0
        moved = [
            self.d[:, i] + a + b
            for i, (a, b) in enumerate(zip(_times(self.A, e_cols), _times(self.B, [U[:, 0], U[:, 1]]), strict=True))
        ]
        self.dynamics = [E[1:, i] == moved[i] for i in range(3)]
        # the cvxpy expression on the left: a numpy array there would compare element by element
        bounds = [U >= np.tile(lim.u_min, (T, 1)), U <= np.tile(lim.u_max, (T, 1)), S >= 0]  # noqa: SIM300
        if self.Sa is not None:
            bounds.append(self.Sa >= 0)
        s_box = S[:, n_obs]
        box = [
            E[1:, 0] + s_box >= self.box[:, 0],
            E[1:, 0] - s_box <= self.box[:, 1],
            E[1:, 1] + s_box >= self.box[:, 2],
            E[1:, 1] - s_box <= self.box[:, 3],
        ]
        self.obstacles = [
            cp.multiply(self.normal_x[:, i], E[1:, 0]) + cp.multiply(self.normal_y[:, i], E[1:, 1]) + S[:, i]
            >= self.offset[:, i]
            for i in range(n_obs)
        ]
        self.agent_rows = self._agent_constraints(T, K) if K else []
        common = [self.initial, *self.dynamics, *bounds, *box, *self.extra_constraints()]
        self.problem = cp.Problem(self.objective, common + self.obstacles + self.agent_rows)
        # a cold start's first phase leaves the obstacles (and the agents) out
        without = common if n_obs or K else None
        self.problem_without_obstacles = cp.Problem(self.objective, without) if without is not None else self.problem

    def _agent_constraints(self, T: int, K: int) -> list[cp.Constraint]:
        """The agents' rows (the module docstring), their normals and right-hand sides as Parameters."""
        E, Ra, Sa = self.E, self.Ra, self.Sa
        assert Sa is not None
        self.agent_normal = [
            (cp.Parameter((Ra, K)), cp.Parameter((Ra, K))) for _ in range(2 if self.agent_midpoints else 1)
        ]
        self.agent_offset = [cp.Parameter((Ra, K)) for _ in self.agent_normal]
        rows = []
        mid_x, mid_y = 0.5 * (E[:Ra, 0] + E[1 : Ra + 1, 0]), 0.5 * (E[:Ra, 1] + E[1 : Ra + 1, 1])
        for g, ((nx, ny), offset) in enumerate(zip(self.agent_normal, self.agent_offset, strict=True)):
            x, y = (E[1 : Ra + 1, 0], E[1 : Ra + 1, 1]) if g == 0 else (mid_x, mid_y)
            for j in range(K):
                rows.append(cp.multiply(nx[:, j], x) + cp.multiply(ny[:, j], y) + Sa[:, g * K + j] >= offset[:, j])
        return rows

    def agent_slack_values(self) -> np.ndarray:
        """The agents' slacks of the last solve, ``(agent_stages, K or 2 K)``."""
        value = None if self.Sa is None else self.Sa.value
        if value is None:
            raise RuntimeError("cvxpy: no agent slacks (no agents, or solve first)")
        return np.asarray(value)

    def extra_constraints(self) -> list[cp.Constraint]:
        """Constraints added to the QP: none here.  Prototype a new convex constraint by returning it,
        e.g. ``[cp.abs(cp.diff(self.U[:, 1])) <= 0.5]`` (a turn-rate change limit)."""
        return []

    def set_nominal(
        self,
        e0: np.ndarray,
        window: np.ndarray,
        E_nom: np.ndarray,
        U_nom: np.ndarray,
        y: np.ndarray | None = None,
        margins: StageMargins | None = None,
        agents: AgentStages | None = None,
    ) -> None:
        """Write the parameters of the QP around ``(E_nom (T+1, 3), U_nom (T, 2))`` along ``window (T+1, 3)``
        (``margins``: chance constraints' tightening; ``agents``: the moving agents' slots, None: their rows
        unused; see the module docstring)."""
        sc, T, dt = self.scenario, self.T, self.scenario.dt
        E_nom, U_nom, window = (np.asarray(a, dtype=float) for a in (E_nom, U_nom, window))
        Et = E_nom[:-1]
        x_hat = Et + window[:-1]
        F = error_step(Et, U_nom, window[:-1], window[1:], dt)
        A_exact, B = unicycle_jacobians(x_hat, U_nom, dt)
        A = A_exact
        stopped = U_nom[:, 0] < self.v_floor
        if stopped.any():
            A_floor, _ = unicycle_jacobians(x_hat, np.column_stack([np.full(T, self.v_floor), U_nom[:, 1]]), dt)
            A = np.where(stopped[:, None, None], A_floor, A_exact)
        correction = np.zeros(T)
        if y is not None:
            y_next = np.asarray(y, dtype=float)[3 : 3 * (T + 1)].reshape(T, 3)[:, :2]
            correction = np.einsum("ti,ti->t", (A - A_exact)[:, :2, 2], y_next)
        self.e0.value = np.asarray(e0, dtype=float)
        for i in range(3):
            for j in range(3):
                self.A[i][j].value = A[:, i, j]
            for j in range(2):
                self.B[i][j].value = B[:, i, j]
        self.d.value = F - np.einsum("tij,tj->ti", A, Et) - np.einsum("tij,tj->ti", B, U_nom)
        J = self.cost.stage_residual_jacobian(Et)
        z_hat = np.hstack([Et, U_nom])
        for k in range(5):
            for j in range(5):
                self.J[k][j].value = J[:, k, j]
        self.c.value = self.cost.stage_residual(Et, U_nom) - np.einsum("tkj,tj->tk", J, z_hat)
        J_T = self.cost.terminal_residual_jacobian(E_nom[T])
        self.J_T.value = J_T
        self.c_T.value = self.cost.terminal_residual(E_nom[T]) - J_T @ E_nom[T]
        self.heading_nominal.value = E_nom[:, 2]
        self.heading_correction.value = correction
        r_next = window[1:, :2]
        heading = E_nom[1:, 2] + window[1:, 2]
        directions = np.column_stack([np.cos(heading), np.sin(heading)])
        if self.n_obs:
            points, radii = E_nom[1:, :2] + r_next, sc.obstacle_radii + sc.safety_margin
            a, b = tangent_halfspaces(points, sc.obstacle_centers, radii, directions)
            extra = None if margins is None else margins.discs
            if self.slotted:  # stage t's rows: its nearest discs
                idx = nearest_slots(disc_distances(points, sc.obstacle_centers, radii), self.n_obs)
                a, b = np.take_along_axis(a, idx[..., None], axis=1), np.take_along_axis(b, idx, axis=1)
                extra = None if extra is None else np.take_along_axis(extra, idx, axis=1)
            self.normal_x.value, self.normal_y.value = a[:, :, 0], a[:, :, 1]
            offset = b - np.einsum("tik,tk->ti", a, r_next)
            self.offset.value = offset if extra is None else offset + extra
        if self.K:
            Ra = self.Ra
            self._set_agents(agents, E_nom[: Ra + 1, :2] + window[: Ra + 1, :2], window[: Ra + 1, :2], directions[:Ra])
        lo_x, hi_x, lo_y, hi_y = self._workspace
        box = np.column_stack([lo_x - r_next[:, 0], hi_x - r_next[:, 0], lo_y - r_next[:, 1], hi_y - r_next[:, 1]])
        if margins is not None:
            box[:, 0::2] += margins.box
            box[:, 1::2] -= margins.box
        self.box.value = box

    def _set_agents(self, agents: AgentStages | None, p: np.ndarray, r: np.ndarray, directions: np.ndarray) -> None:
        """The agents' rows' parameters at the nominal positions ``p`` ``(R+1, 2)`` (reference ``r``), the first
        ``R = agent_stages`` stages."""
        R, K = self.Ra, self.K
        groups = [] if agents is None else agents.groups()
        points = (p[1:], r[1:]), (0.5 * (p[:-1] + p[1:]), 0.5 * (r[:-1] + r[1:]))
        for g, (normal, offset) in enumerate(zip(self.agent_normal, self.agent_offset, strict=True)):
            if g >= len(groups):
                normal[0].value, normal[1].value, offset.value = (
                    np.zeros((R, K)),
                    np.zeros((R, K)),
                    np.full((R, K), UNUSED),
                )
                continue
            (centers, radii, used), (nominal, ref) = groups[g], points[g]
            a, b = stage_halfspaces(nominal, centers, radii, directions)
            normal[0].value = np.where(used, a[..., 0], 0.0)
            normal[1].value = np.where(used, a[..., 1], 0.0)
            offset.value = np.where(used, b - np.einsum("tjk,tk->tj", a, ref), UNUSED)

    def solve(self, solver: str = "CLARABEL", *, obstacles: bool = True, **kwargs: Any) -> tuple[str, int]:
        """Solve at the current parameters; returns cvxpy's status and the solver's iterations."""
        problem = self.problem if obstacles else self.problem_without_obstacles
        problem.solve(solver=solver, **kwargs)
        stats = problem.solver_stats
        iterations = stats.num_iters if stats is not None and stats.num_iters is not None else -1
        return str(problem.status), int(iterations)

    def solution(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``E, U, S`` of the last solve."""
        E, U, S = self.E.value, self.U.value, self.S.value
        if E is None or U is None or S is None:
            raise RuntimeError("cvxpy: no solution (solve first)")
        return E, U, S

    def dynamics_duals(self) -> np.ndarray:
        """The duals of ``e_0 = e0`` and the dynamics, ``3 (T+1)`` in the hand-built QP's row order and
        OSQP's sign convention (``P z + q + A' y = 0`` with rows ``e_{t+1} - A_t e_t - B_t u_t``)."""
        y = np.empty((self.T + 1, 3))
        y[0] = self.initial.dual_value
        for i, row in enumerate(self.dynamics):
            y[1:, i] = row.dual_value
        return y.ravel()  # cvxpy's equality duals already follow OSQP's convention


def solve_linearised_qp(
    scenario: Scenario,
    e0: np.ndarray,
    window: np.ndarray,
    E_nom: np.ndarray,
    U_nom: np.ndarray,
    *,
    slack_penalty: float = 1e4,
    heading_reg: float = 1e-3,
    v_floor: float = 0.05,
    y: np.ndarray | None = None,
    margins: StageMargins | None = None,
    solver: str = "CLARABEL",
    disc_slots: int = 0,
    agents: AgentStages | None = None,
    agent_penalty: float = 1e3,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    """Solve the QP around the nominal ``(E_nom (T+1, 3), U_nom (T, 2))``; returns ``(E, U, S, objective)``
    (the objective includes constants).  ``agents``: the moving agents' slots (their count and midpoints from it)."""
    model = ParametricQP(
        scenario,
        len(U_nom),
        slack_penalty=slack_penalty,
        heading_reg=heading_reg,
        v_floor=v_floor,
        disc_slots=disc_slots,
        agent_slots=0 if agents is None else agents.radii.shape[1],
        agent_stages=0 if agents is None else agents.radii.shape[0],
        agent_midpoints=agents is not None and agents.midpoints,
        agent_penalty=agent_penalty,
    )
    model.set_nominal(e0, window, E_nom, U_nom, y=y, margins=margins, agents=agents)
    status, _ = model.solve(solver)
    if status not in ("optimal", "optimal_inaccurate"):
        raise RuntimeError(f"cvxpy: {status}")
    return (*model.solution(), float(model.problem.value))
