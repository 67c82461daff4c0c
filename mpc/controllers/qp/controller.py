"""The convex CEC: a receding-horizon controller that solves the linearised QP of :mod:`.layout`.

Each step linearises around a nominal plan ``z^`` (the last trusted solution shifted by one
step and re-anchored at the measured error, :mod:`mpc.controllers.warmstart`; its last state
extended by one nonlinear step) and solves the QP, warm-started from ``z^`` and the shifted
duals.

**RTI / SQP.**  ``sqp_iters = 1`` solves one QP per step (a real-time iteration).  With more,
the linearisation is repeated around the new iterate, each step ``d = z_QP - z^`` damped by a
backtracking line search (``alpha = 1, 1/2, .. 1/64``) on the L1 merit function of
:meth:`LinearisedQP.merit <mpc.controllers.qp.layout.LinearisedQP.merit>`::

    phi(z) = plan cost + nu * (distance violations) + mu * ||dynamics defects||_1
    mu >= 2 max |y_dynamics|,   nu = min(slack_penalty, max(nu, 2 max |y_obstacles, box|))

(weights just above the QP's multipliers), until ``max |alpha d| <= sqp_tol``.

**Cold starts** (the first step, in :meth:`~mpc.controllers.base.Controller.warm_up` before
the loop, and the first after a failure) iterate to convergence in RTI mode too, in two phases
(:meth:`ConvexMPC._cold_start`): SQP without the obstacle rows
from the feed-forward rollout, so that the cost, not the guess, decides on which side of a
disc the plan goes; then SQP with the half-spaces at that plan.  With a guide the cold start begins at the guide's
plan, without the first phase (the guide has chosen each disc's side), and each step's answer goes through the
guide's check (:class:`~mpc.controllers.guide.GuideCheck`: the guide's control where the refinement does not cost
less).  An RTI step whose QP moves
``u_0`` by more than ``rti_step_limit`` from the nominal (beyond where the linearisation
holds) is iterated to convergence the same way.  These solves use a second OSQP object on
the same arrays, set up for accuracy (``cold_eps``); a cold start also restarts OSQP's
adapted step size ``rho``, so a controller that ran before repeats a fresh one's run.

**Bounded steps.**  Inside the loop a step may have a budget (:class:`StepBudget`): at most
``step_qps`` QPs and ``step_iters`` OSQP iterations in all (RTI, converged re-solve, cold start,
candidates; both off by default), and with a deadline (``max_step_ms``) the time left, passed to
OSQP as its ``time_limit``.  What does not fit carries over: a converged re-solve cut short leaves its last
accepted iterate as the plan, from which the next step goes on; an RTI QP cut short applies the
previous plan shifted, which stays the next nominal.  Only the start-up solve is unbounded.

A QP answer is used (and warm-starts the next step) only if the solver trusts it and it is
finite with controls and slacks within ``bound_tol`` of their bounds; otherwise the step
falls back (:meth:`Controller.fallback <mpc.controllers.base.Controller.fallback>`) and the
next step starts cold.  Why each choice: docs/design.md.

**Candidate plans** (``candidates = true``, :mod:`mpc.controllers.candidates`): where obstacles are
near, the step above is the incumbent (its half-spaces on the side its plan passes each disc) and
every other homotopy class gets ``sqp_iters`` QPs of its own on the same matrices and solver
(:meth:`ConvexMPC._candidates`); the cheapest rolled-out plan wins, with hysteresis.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from ...dynamics import error_step
from ...errors import OptionError
from ...scenario import Scenario
from ..agents import AgentPlanner
from ..base import Controller, Decision, Failure
from ..budget import Cut, StepBudget
from ..candidates import (
    CANDIDATE_EXTRAS,
    CandidatePlanner,
    Nearby,
    step_extras,
)
from ..chance import (
    MARGIN_EXTRAS,
    ChanceModel,
    margin_summary,
)
from ..guide import GUIDE_EXTRAS, Applied, GuideCheck, GuidePlan, guide_errors, guide_extras, resolve_guide
from ..terminal import resolve_terminal
from ..warmstart import applied_plan, feedforward_guess, reanchor_plan, window_error
from .backends import CvxpyBackend, OSQPBackend, QpsolversBackend
from .layout import HalfSpaces, LinearisedQP, ReferenceWindow, merit_value
from .options import ConvexOptions

Backend = OSQPBackend | QpsolversBackend | CvxpyBackend


@dataclass(frozen=True, slots=True)
class SQPResult:
    """What a run of QPs from one nominal gave: the last accepted iterate and its duals, the status
    text, solver iterations and QPs in all, and ``failure``: why the first QP gave nothing usable
    (``None`` otherwise; ``status`` then says how)."""

    z: np.ndarray
    y: np.ndarray | None
    status: str
    iterations: int
    qp_solves: int
    failure: Failure | None


class ConvexMPC(Controller):
    """Linearised CEC: one sparse QP per step (RTI) or several (SQP), OSQP, a qpsolvers backend or cvxpy.

    The registered solvers ``osqp`` (RTI), ``osqp-sqp`` (``sqp_iters=10``), ``cvxpy``
    (``backend="cvxpy"``) and ``qpsolvers:NAME`` (``backend=NAME``) are this class.  The QP is
    :class:`~mpc.controllers.qp.layout.LinearisedQP`; the strategy (RTI, SQP, cold starts, budgets)
    is the module docstring's.

    Parameters
    ----------
    scenario
        The problem; the horizon is ``scenario.cost.horizon``.
    **options
        :class:`~mpc.controllers.qp.options.ConvexOptions` fields as keywords.

    Raises
    ------
    OptionError
        An unknown option, a value out of bounds, or an option set where it has no effect.
    """

    name = "osqp"
    Options = ConvexOptions
    options: ConvexOptions
    recorded_extras = (*MARGIN_EXTRAS, *CANDIDATE_EXTRAS, *GUIDE_EXTRAS)

    def summarize_extras(self, extras: dict[str, list]) -> dict[str, Any]:
        """The chance constraints' margins over the run (none when they are off)."""
        return margin_summary(extras)

    def __init__(self, scenario: Scenario, **options: Any):
        super().__init__(scenario, **options)
        o = self.options
        self.T = T = scenario.cost.horizon
        self.sqp_iters = o.sqp_iters
        self.sqp_tol = o.sqp_tol
        self.terminal_value = resolve_terminal(self.name, scenario, o.terminal, o.policy)
        self.guide = resolve_guide(self.name, scenario, o.guide, o.policy)
        self.agent_plans = AgentPlanner(scenario, T, o, self.name)
        self.qp = qp = LinearisedQP(
            o.planning_scenario(scenario),
            T,
            slack_penalty=o.qp_slack_penalty,
            heading_reg=o.heading_reg,
            v_floor=o.v_floor,
            terminal_value=self.terminal_value,
            disc_slots=o.disc_slots,
            agent_slots=self.agent_plans.slots,
            agent_stages=o.agent_stages,
            agent_midpoints=o.agent_midpoints,
            agent_penalty=o.agent_penalty_ratio * o.qp_slack_penalty,
        )
        if o.chance_on:
            qp.chance = ChanceModel(scenario, T, o, heading_reg=o.heading_reg, v_floor=o.v_floor)
        self._windows: dict[int, ReferenceWindow] = {}
        self._period = int(getattr(scenario.reference, "period_steps", 0) or 0)
        for k in range(self._period or min(scenario.steps + 1, 2000)):
            self._window(k)
        self.cold_iters = o.cold_iters
        self.cold_tol = o.cold_tol
        self._rti_step_limit = o.rti_step_limit
        self._step_qps, self._step_iters = o.step_qps, o.step_iters
        self._bounded = True  # False while warm_up computes the start-up step
        self.honours_deadline = o.backend == "osqp"  # OSQP takes a time limit; the others cannot be stopped
        tol = o.bound_tol
        slacks = qp.nS + qp.nA  # the static rows' and the agents'
        self._bound_lo = np.concatenate([np.tile(self.u_min, T), np.zeros(slacks)]) - tol
        self._bound_hi = np.concatenate([np.tile(self.u_max, T), np.full(slacks, np.inf)]) + tol
        self._US = slice(qp.nE, qp.n)
        self.candidate_plans = CandidatePlanner(scenario, o)
        self.check = GuideCheck(scenario, self.cost, self.guide) if self.guide is not None and o.guide_check else None
        self.reset()

    def _backends(self, o: ConvexOptions) -> tuple[Backend, Backend]:
        """The solver of every step's QPs, and the accurate one of cold starts and converged RTI steps."""
        qp = self.qp
        if o.backend == "cvxpy":
            cvx = CvxpyBackend(qp, accept_inaccurate=o.accept_inaccurate)
            return cvx, cvx
        if o.backend != "osqp":
            try:
                qps = QpsolversBackend(qp, o.backend)
            except OptionError as exc:
                raise OptionError(f"{self.name}: {exc}") from None
            return qps, qps
        default_eps = 1e-3 if self.sqp_iters == 1 else 1e-6
        eps_abs = default_eps if o.eps_abs is None else o.eps_abs
        eps_rel = default_eps if o.eps_rel is None else o.eps_rel

        def osqp_backend(eps: float, rho_tolerance: float) -> OSQPBackend:
            return OSQPBackend(
                qp,
                {
                    "verbose": False,
                    "warm_starting": True,
                    "polishing": o.polish,
                    "eps_abs": min(eps_abs, eps),
                    "eps_rel": min(eps_rel, eps),
                    "max_iter": o.qp_max_iter,
                    "check_termination": o.check_termination,
                    "scaling": o.scaling,
                    "check_dualgap": False,  # primal and dual residuals decide, as in OSQP 0.6
                    "adaptive_rho_interval": o.adaptive_rho_interval,
                    "adaptive_rho_tolerance": rho_tolerance,
                },
                accept_inaccurate=o.accept_inaccurate,
            )

        rho_tol = o.adaptive_rho_tolerance
        tight_rho_tol = 20.0 if rho_tol is None else rho_tol
        if self.sqp_iters > 1:
            tight = osqp_backend(np.inf, tight_rho_tol)
            return tight, tight
        # RTI keeps OSQP's default rho tolerance; its accurate solves get their own OSQP object (same arrays)
        return osqp_backend(np.inf, 5.0 if rho_tol is None else rho_tol), osqp_backend(o.cold_eps, tight_rho_tol)

    # ------------------------------------------------------------------ state
    def reset(self) -> None:
        """Forget plans and warm starts, and set the solvers up afresh, so that a reused controller
        repeats a new one's run to the bit (OSQP keeps state across solves that a restart of ``rho``
        alone does not clear; two set-ups cost ~1 ms a run)."""
        super().reset()
        self.qp.agents = None  # the agents' rows inactive until a step measures them
        self._z: np.ndarray | None = None  # last trusted primal solution (the next nominal, shifted)
        self._y: np.ndarray | None = None  # and its duals
        # a first linearisation, so the solver is set up with realistic values (the pattern is fixed anyway)
        if self.terminal_value is not None:  # the stage a fresh controller sets up with
            self.qp.terminal_stage = self.terminal_value.stage(0)
        w0 = self._window(0)
        e0 = window_error(self.scenario.start, w0.ref)
        E, U = feedforward_guess(self.scenario, e0, w0.ref)
        self.qp.linearise(e0, w0, E, U)
        self.backend, self.accurate_backend = self._backends(self.options)
        self.candidate_plans.reset()

    def warm_up(self, x0: np.ndarray, max_step_ms: float | None = None) -> None:
        """The start-up step (a cold start, to convergence): unbounded, before the loop."""
        self._bounded = False
        try:
            super().warm_up(x0, max_step_ms)
        finally:
            self._bounded = True

    def _budget(self) -> StepBudget:
        """This step's budget: ``step_qps`` QPs, ``step_iters`` iterations, the deadline (none in warm_up).

        With no plan to carry over to (a first step without :meth:`warm_up`: the fallback is a stop), the
        QPs and iterations are not bounded; a deadline still is."""
        deadline = self._deadline if self.honours_deadline else None
        if not self._bounded:
            return StepBudget.unbounded()
        if self._plan_u is None:
            return StepBudget(math.inf, math.inf, deadline)
        return StepBudget(self._step_qps or math.inf, self._step_iters or math.inf, deadline)

    def _forget_warm_start(self) -> None:
        self._z = self._y = None

    def _window(self, k: int) -> ReferenceWindow:
        """``Scenario.reference_window(k, T+1)`` and its derived data, computed once per step index.

        A periodic reference repeats its windows, so they are keyed by ``k`` modulo the period.
        """
        key = k % self._period if self._period else k
        w = self._windows.get(key)
        if w is None:
            w = self._windows[key] = self.qp.window(self.scenario.reference_window(k, self.T + 1))
        return w

    def _guess(
        self, k: int, x: np.ndarray, e0: np.ndarray, win: ReferenceWindow
    ) -> tuple[np.ndarray, np.ndarray | None, bool, GuidePlan | None]:
        """Nominal primal/dual and whether it is a warm start: the guide's plan with the shifted duals (a guided
        step), else the shifted previous solution; where there is no solution to go on from (a cold start),
        the guide's plan, else a feed-forward rollout; and the guide's plan where it gave the nominal."""
        qp = self.qp
        plan = None if self.guide is None else self.guide.plan(k, x, self.T)
        cold = self._z is None or self._y is None
        if self._z is None or self._y is None:
            z, y = qp.pack(*feedforward_guess(self.scenario, e0, win.ref)), None
        else:
            z, y = self._z[qp.shift_x], self._y[qp.shift_y]
        E, U, _ = qp.unpack(z)
        if plan is not None:  # the guide's errors and controls; the slacks stay the shifted solution's
            E[:] = guide_errors(plan, win.ref, e0)
            U[:] = plan.U
            self._guided = (E.copy(), U.copy())  # the guide's plan as errors (a solve may change the nominal)
        elif not cold:
            reanchor_plan(E, e0)
        return z, y, not cold, plan

    def _usable(self, z: np.ndarray, y: np.ndarray) -> bool:
        """A QP iterate may be used (and warm-start the next) only if finite and within bounds."""
        zUS = z[self._US]
        # z.z + y.y is finite exactly when every entry is (or overflows: rejected too, rightly)
        return bool(math.isfinite(z @ z + y @ y) and (zUS >= self._bound_lo).all() and (zUS <= self._bound_hi).all())

    # ------------------------------------------------------------------ the step
    def __call__(self, k: int, x: np.ndarray, max_step_ms: float | None = None) -> Decision:
        """As :meth:`Controller.__call__`; without a time limit (nor a warmed-up first step), the base
        class's checks of ``u`` are skipped, since :meth:`solve` only returns range-checked, clipped controls."""
        if max_step_ms is not None or self._first_step is not None:
            return super().__call__(k, x, max_step_ms)
        try:
            return self.solve(k, np.asarray(x, dtype=float))
        except Exception as exc:  # noqa: BLE001 - a solver that raises must not end the run
            self._z = self._y = None
            return self.fallback_decision(Failure.ERROR, f"{type(exc).__name__}: {exc}")

    def solve(self, k: int, x: np.ndarray) -> Decision:
        qp = self.qp
        win = self._window(k)
        if self.terminal_value is not None:
            qp.terminal_stage = self.terminal_value.stage(k)
        e0 = window_error(x, win.ref)
        if not np.isfinite(e0).all():
            self._z = self._y = None
            return self.fallback_decision(Failure.STATE, f"non-finite state {x.tolist()}")
        z, y, shifted, guided = self._guess(k, x, e0, win)
        extend = guided is None  # a shifted plan repeats its last state: the first linearisation extends it
        budget = self._budget()
        qp.margins = None  # chance constraints: this step's margins come from its first linearisation
        if self.agent_plans.on:  # the agents' slots of this step, about its nominal plan
            qp.agents = self.agent_plans.stages(self.agents, z[: qp.nE].reshape(self.T + 1, 3) + win.ref)
        H = self.candidate_plans
        near = H.observe(k, x, win.ref, z[: qp.nE].reshape(self.T + 1, 3)) if H.options.candidates_active else None
        sided, blocked = None, False  # the half-spaces on the side the shifted plan passes each nearby disc
        if near is not None and shifted:
            E = z[: qp.nE].reshape(self.T + 1, 3)
            blocked = H.stalled(E, win.ref, near)
            if H.options.candidates:
                sided = H.halfspaces(H.sides(E[:, :2] + win.ref[:, :2], near), near, win.directions)
        near = H.for_step(near, blocked)
        if blocked:  # the shifted plan is stopped by a disc: only the candidates, from fresh nominals
            r = SQPResult(z, None, "blocked by an obstacle", 0, 0, Failure.BLOCKED)
        elif shifted:
            r = self._sqp(e0, win, z, y, self.sqp_iters, self.sqp_tol, extend, self.backend, budget, halfspaces=sided)
            i = qp.nE  # u_0 = (z[i], z[i + 1]): the control applied now (scalar reads: this is the hot path)
            if (
                self.sqp_iters == 1
                and r.failure is None
                and self._rti_step_limit
                and max(abs(r.z[i] - z[i]), abs(r.z[i + 1] - z[i + 1])) > self._rti_step_limit
            ):
                # the QP moved the control to apply far from the nominal, beyond where its linearisation
                # holds: iterate this step to convergence (from the same nominal, damped), as a cold start
                # within a budget its first QP (the RTI's, at a tighter tolerance) starts from the RTI answer
                c = self._converge(
                    e0, win, z, y, extend, budget, halfspaces=sided, qp_start=(r.z, r.y) if budget.bounded else None
                )
                best = c if c.failure is None else r  # should converging fail, the RTI answer stands
                r = SQPResult(best.z, best.y, best.status, r.iterations + c.iterations, r.qp_solves + c.qp_solves, None)
        else:
            r = self._cold_start(e0, win, z, budget, free=guided is None)
        margins = qp.margins  # the incumbent's (each candidate fixes its own at its own nominal)
        choice = step_extras(None, 1)
        if near is not None and shifted:
            r, choice = self._candidates(x, e0, win, near, r, budget)
        if r.failure is not None:
            if budget.cut is not None and shifted and self._plan_age + 2 < self.T:
                # out of budget or time, not a failure of the problem: apply the previous plan shifted, which stays
                # the next step's nominal (the work carries over); a plan run down to its last stages starts cold
                self._z, self._y = z, y
                return self.fallback_decision(
                    Failure(budget.cut.value), r.status, iterations=r.iterations, extras={"qp_solves": r.qp_solves}
                )
            self._z = self._y = None  # never warm-start from a rejected iterate
            return self.fallback_decision(
                r.failure, r.status, iterations=r.iterations, cut_by=budget.cut, extras={"qp_solves": r.qp_solves}
            )
        E, U, S = qp.unpack(r.z)
        E[0] = e0  # exact, where the solver met e_0 = e0 only to its tolerance
        np.minimum(U, self.u_max, out=U)  # within bound_tol already; make it exact
        np.maximum(U, self.u_min, out=U)
        self._z, self._y = r.z, r.y
        self._plan_u, self._plan_age = U, 0  # remember_plan, without its copy: U is ours alone
        extras = {"slack": float(S.sum()), "qp_solves": r.qp_solves, **choice}
        if margins is not None:
            extras["margin_1"], extras["margin_T"] = margins.first_last()
        plan = E + win.ref
        if guided is not None:
            tv = self.terminal_value
            terminal = None if tv is None else tv.at_stage(qp.terminal_stage)
            Eg, Ug = self._guided
            extra = self._agent_cost()  # the agents' cost of both plans, where there are agents
            agents = {} if extra is None else {"extra": extra}
            verdict = None if self.check is None else self.check(k, x, win.ref, U, guided, terminal, **agents)
            extras.update(
                guide_extras(self.cost, Eg, Ug, guided.X, plan, self.scenario.obstacle_centers, terminal, verdict)
            )
            if verdict is not None and verdict.applied is Applied.GUIDE:  # the refinement did not improve on it
                U = np.clip(Ug, self.u_min, self.u_max)
                self._plan_u, plan = U, np.asarray(guided.X, dtype=float)
        if self._yields(x, U[0]):  # the first step drives into a predicted agent: stop instead
            U = U.copy()
            U[0, 0] = self.u_min[0]
            plan = self.applied(k, x, U[0])
            extras["yielded"] = True
        status = r.status if budget.cut is None else f"{r.status}; {budget.cut}: carried over"
        return Decision(
            u=U[0].copy(),
            status=status,
            cut_by=budget.cut,
            iterations=r.iterations,
            plan=plan,
            guide=None if guided is None else guided.X,
            extras=extras,
        )

    def _yields(self, x: np.ndarray, u: np.ndarray) -> bool:
        """Whether this step yields to an agent (``agent_yield``, :meth:`AgentStages.intrudes
        <mpc.controllers.agents.AgentStages.intrudes>`)."""
        ag = self.qp.agents
        return ag is not None and self.agent_plans.yields and ag.intrudes(x, u, self.scenario.dt)

    def _agent_cost(self):
        """The agents' cost of rolled-out plans (:meth:`AgentStages.plan_cost
        <mpc.controllers.agents.AgentStages.plan_cost>`) at this step's forecast, for the guide's check and the
        candidates' choice; None without agents."""
        ag = self.qp.agents
        if ag is None:
            return None
        penalty = self.qp.agent_penalty
        return lambda X: ag.plan_cost(X, penalty)

    def applied(self, k: int, x: np.ndarray, u: np.ndarray) -> np.ndarray | None:
        """A shield applied ``u`` instead of this step's ``u_0``: the stored solution (the next step's nominal,
        shifted) becomes the plan that starts with ``u``, its errors rolled from the measured error, the duals
        kept; returns its world states."""
        if self._z is None:
            return None
        qp, win = self.qp, self._window(k)
        E, U, _ = qp.unpack(self._z)  # views: the stored solution changes in place
        U[0] = u
        E[:] = applied_plan(window_error(x, win.ref), U, win.ref, self.scenario.dt)
        self._plan_u, self._plan_age = U, 0
        return E + win.ref

    # ------------------------------------------------------------------ candidate plans (homotopy classes)
    def _candidates(
        self, x: np.ndarray, e0: np.ndarray, win: ReferenceWindow, near: Nearby, r: SQPResult, budget: StepBudget
    ) -> tuple[SQPResult, dict]:
        """The plan of this step's class choice (:mod:`mpc.controllers.candidates`) and its extras.

        ``r`` (unless it failed): the incumbent, the step as without candidates (from the shifted
        plan); its class is that of its plan.  Each other class gets ``sqp_iters`` QPs (RTI: one,
        no converged re-solve) around its own shifted last solution, or a fresh nominal where it has
        none or that is blocked, with the half-spaces on its side.  The selector picks among them by
        the cost of their controls rolled out; each class's solution is kept for the next step.
        """
        qp, H, dt = self.qp, self.candidate_plans, self.scenario.dt
        solved, others = H.begin(near, x, win.ref, None if r.failure else qp.unpack(r.z)[0], (r.z, r.y))
        iters, n_qp = r.iterations, r.qp_solves
        for key in others:  # 1-3 candidates
            if not budget.allows_qp():  # the rest wait for the next step (each class keeps its memory)
                break
            kept = H.memory.get(key)
            if kept is not None:
                zc, yc = kept[0][qp.shift_x], kept[1][qp.shift_y]
                Ec, Uc, _ = qp.unpack(zc)
                reanchor_plan(Ec, e0)
                Ec[-1] = error_step(Ec[-2], Uc[-1], win.ref[-2], win.ref[-1], dt)  # what extend_last does
            if kept is None or H.stalled(Ec, win.ref, near):
                Ec, Uc = H.nominal(key, near, e0, win.ref)
                zc, yc = qp.pack(Ec, Uc), r.y
            qp.margins = None  # chance constraints: margins at this candidate's own nominal
            c = self._sqp(
                e0,
                win,
                zc,
                yc,
                self.sqp_iters,
                self.sqp_tol,
                False,
                self.backend,
                budget,
                halfspaces=H.halfspaces(key, near, win.directions),
            )
            iters, n_qp = iters + c.iterations, n_qp + c.qp_solves
            if c.failure is None:
                solved[key] = (c.z, c.y)
        if not solved:
            H.memory.clear()
            return SQPResult(r.z, r.y, r.status, iters, n_qp, r.failure), step_extras(None, 0)
        U_all = np.stack([np.clip(qp.unpack(zs)[1], self.u_min, self.u_max) for zs, _ in solved.values()])
        tv = self.terminal_value
        terminal = None if tv is None else tv.at_stage(qp.terminal_stage)
        key = H.finish(x, win.ref, solved, U_all, self.cost, qp.slack_penalty, terminal, extra=self._agent_cost())
        z, y = solved[key]
        return SQPResult(z, y, r.status, iters, n_qp, None), step_extras(key, len(solved))

    def _sqp(
        self,
        e0: np.ndarray,
        win: ReferenceWindow,
        z: np.ndarray,
        y: np.ndarray | None,
        max_qps: int,
        tol: float,
        extend: bool,
        backend: Backend,
        budget: StepBudget,
        obstacles: bool = True,
        halfspaces: HalfSpaces | None = None,
        qp_start: tuple | None = None,
    ) -> SQPResult:
        """Up to ``max_qps`` QPs from the nominal ``z`` (one: RTI), each SQP step damped by the merit,
        within ``budget`` (a QP cut by it counts as failed: the last accepted iterate stands).

        ``extend``: ``z`` is a shifted plan, whose last state the first linearisation extends.
        ``halfspaces``: passed to :meth:`LinearisedQP.linearise` (a homotopy class's tangent side).
        ``qp_start``: the first QP's warm start ``(z, y)``, where it differs from the nominal's (a converged
        re-solve starts from the RTI answer of the same QP: far fewer iterations to the tighter tolerance).
        """
        qp = self.qp
        E, U, _ = qp.unpack(z)
        total_iters, mu, nu, status = 0, 1.0, 1.0, ""
        parts: tuple[float, float, float] | None = None  # the merit parts of z, once a line search accepted it
        for it in range(max_qps):
            if not budget.allows_qp():
                if it > 0:
                    return SQPResult(z, y, status, total_iters, it, None)
                return SQPResult(z, y, "no QP solved within the step's budget", 0, 0, Failure(budget.cut or Cut.BUDGET))
            # a shifted plan repeats its last state: extend it by one nonlinear step instead
            point = qp.linearise(
                e0, win, E, U, extend_last=(it == 0 and extend), obstacles=obstacles, y=y, halfspaces=halfspaces
            )
            z_start, y_start = qp_start if it == 0 and qp_start is not None else (z, y)
            max_iter, time_limit_ms = budget.limits()
            sol = backend.solve(point, z_start, y_start, max_iter=max_iter, time_limit_ms=time_limit_ms)
            budget.spend(sol.iterations)
            total_iters += sol.iterations
            if not sol.ok and y is not None and backend.dual_warm_start and budget.allows_qp():
                # a warm start can leave OSQP's adaptive step size oscillating (duals of the size of
                # slack_penalty); the same QP once more from the primal guess alone, rho restarted
                backend.restart()
                sol = backend.solve(point, z, None, *budget.limits())
                budget.spend(sol.iterations)
                total_iters += sol.iterations
            if budget.bounded:
                budget.mark(sol.cut)
            if not sol.ok or not self._usable(sol.z, sol.y):
                if it > 0:
                    # a later SQP iteration failed: keep the last accepted iterate (it came from trusted QPs)
                    return SQPResult(z, y, f"{status}; stopped at QP {it + 1}: {sol.status}", total_iters, it, None)
                if not sol.ok:
                    return SQPResult(z, y, sol.status, total_iters, 1, Failure.SOLVER)
                text = f"{sol.status}: rejected iterate (non-finite or out of bounds)"
                return SQPResult(z, y, text, total_iters, 1, Failure.REJECTED)
            status = sol.status
            if max_qps == 1:
                return SQPResult(sol.z, sol.y, status, total_iters, 1, None)
            # SQP: damp the step by backtracking on the L1 merit function, its penalty weights just above the
            # QP's multipliers (a weight far above them, e.g. slack_penalty, makes the merit reject good steps:
            # the Maratos effect)
            d = sol.z - z
            mu = max(mu, 2.0 * float(np.abs(sol.y[: qp.nE]).max()))
            nu = min(qp.slack_penalty, max(nu, 2.0 * float(np.abs(sol.y[qp.nE : qp.r_u]).max())))
            if qp.agents is not None:  # the agents' violations weigh agent_penalty / slack_penalty of nu
                y_agents = float(np.abs(sol.y[qp.r_agents :]).max())
                nu = min(qp.slack_penalty, max(nu, 2.0 * y_agents * qp.slack_penalty / qp.agent_penalty))
            phi0 = merit_value(parts if parts is not None else qp.merit_parts(e0, win, z, obstacles), mu, nu)
            alpha, parts = 1.0, None  # parts: the accepted plan's merit parts, the next iteration's phi0
            while alpha > 1.0 / 64:
                trial = qp.merit_parts(e0, win, z + alpha * d, obstacles)
                if not merit_value(trial, mu, nu) > phi0:
                    parts = trial
                    break
                alpha *= 0.5
            z = z + alpha * d
            y = sol.y
            E, U, _ = qp.unpack(z)
            if alpha * float(np.abs(d[: qp.nE + qp.nU]).max()) <= tol:
                break
        return SQPResult(z, y, status, total_iters, it + 1, None)

    def _cold_start(
        self, e0: np.ndarray, win: ReferenceWindow, z: np.ndarray, budget: StepBudget, free: bool = True
    ) -> SQPResult:
        """The first step, or the first after a failure: SQP from the guess ``z``, in two phases.

        (1) SQP on the QP without its obstacle rows, so that the cost, not the guess (the feed-forward
        rollout), decides where the plan goes; (2) SQP with the half-spaces at that plan, to convergence
        even in RTI mode.  ``free = False`` (the guess is a guide's plan, which has chosen the side of each
        disc) skips (1).  Each phase stops at ``cold_tol`` or after ``cold_iters`` QPs, solved by the
        accurate backend (its ``rho`` restarted, so a cold start does not depend on what ran
        before).  Should phase 2 give nothing, the plain QP at the rollout is the answer, as
        with ``cold_iters = 0``.  Inside the loop (after a failure) all of it is within the step's
        ``budget``, phase 1 within half of its QPs, so that phase 2 gets a chance.
        """
        for backend in {id(self.backend): self.backend, id(self.accurate_backend): self.accurate_backend}.values():
            backend.restart()
        if self.cold_iters:
            zc, yc, iters, n_qp = z, None, 0, 0
            if self.qp.n_obs and free:
                phase = self._converge(e0, win, z, None, False, budget.half(), obstacles=False)
                budget.absorb()
                iters, n_qp = phase.iterations, phase.qp_solves
                if phase.failure is None:
                    zc, yc = phase.z, phase.y
            full = self._converge(e0, win, zc, yc, False, budget)
            if full.failure is None:
                return SQPResult(full.z, full.y, full.status, iters + full.iterations, n_qp + full.qp_solves, None)
        return self._sqp(e0, win, z, None, self.sqp_iters, self.sqp_tol, False, self.backend, budget)

    def _converge(
        self,
        e0: np.ndarray,
        win: ReferenceWindow,
        z: np.ndarray,
        y: np.ndarray | None,
        extend: bool,
        budget: StepBudget,
        obstacles: bool = True,
        halfspaces: HalfSpaces | None = None,
        qp_start: tuple | None = None,
    ) -> SQPResult:
        """SQP to ``cold_tol`` (at most ``cold_iters`` QPs, or ``sqp_iters`` if more) on the accurate backend."""
        n = max(self.cold_iters, self.sqp_iters)
        tol = min(self.cold_tol, self.sqp_tol) if self.sqp_iters > 1 else self.cold_tol
        return self._sqp(e0, win, z, y, n, tol, extend, self.accurate_backend, budget, obstacles, halfspaces, qp_start)
