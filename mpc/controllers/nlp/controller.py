"""The exact CEC's controller: :class:`NonlinearMPC`, a step's solves, candidate plans and deadlines."""

from __future__ import annotations

import dataclasses
import time
from typing import Any

import casadi as ca
import numpy as np

from ...dynamics import error_step
from ...scenario import Scenario
from ..agents import AgentPlanner, AgentStages, parked
from ..base import Controller, Decision, Failure
from ..budget import (
    AFTER_SOLVE_MS,
    CHOICE_MS,
    FATROP_ITERATION_MARGIN,
    NLP_STEP_RESERVE_MS,
    WATCHED_MIN_ITERATIONS,
    Cut,
    now_ms,
)
from ..candidates import CANDIDATE_EXTRAS, CandidatePlanner, Nearby, step_extras
from ..chance import MARGIN_EXTRAS, ChanceModel, StageMargins, margin_summary
from ..guide import GUIDE_EXTRAS, Applied, GuideCheck, GuidePlan, guide_errors, guide_extras, resolve_guide
from ..terminal import resolve_terminal
from ..warmstart import applied_plan, feedforward_guess, reanchor_plan, shift_plan, window_error
from .options import NLPOptions
from .problem import TrackingNLP
from .solver import FEASIBLE_TOL, DeadlineWatch, NLPSolve, solver_options, solver_outcome, solver_status


class NonlinearMPC(Controller):
    """Receding-horizon CEC with the exact NLP, warm-started from the shifted plan.

    ``plugin="ipopt"`` (interior point, general sparse KKT via MUMPS) or
    ``plugin="fatrop"`` (interior point exploiting the stage structure); both
    solve the very same :class:`TrackingNLP`.  The registered solvers ``ipopt`` and ``fatrop`` are
    this class.

    Parameters
    ----------
    scenario
        The problem; the horizon is ``scenario.cost.horizon``.
    **options
        :class:`NLPOptions` fields as keywords.

    Raises
    ------
    OptionError
        An unknown option, a value out of bounds, or an option set where it has no effect.
    """

    name = "ipopt"
    Options = NLPOptions
    options: NLPOptions
    honours_deadline = True
    recorded_extras = (*MARGIN_EXTRAS, *CANDIDATE_EXTRAS, *GUIDE_EXTRAS)

    def summarize_extras(self, extras: dict[str, list]) -> dict[str, Any]:
        """The chance constraints' margins over the run (none when they are off)."""
        return margin_summary(extras)

    def __init__(self, scenario: Scenario, **options: Any):
        super().__init__(scenario, **options)
        o = self.options
        self.T = scenario.cost.horizon
        self.plugin = o.plugin
        self.terminal_value = resolve_terminal(self.name, scenario, o.terminal, o.policy)
        self.guide = resolve_guide(self.name, scenario, o.guide, o.policy)
        self.chance = ChanceModel(scenario, self.T, o) if o.chance_on else None
        self.agent_plans = AgentPlanner(scenario, self.T, o, self.name)
        self.problem = TrackingNLP(
            o.planning_scenario(scenario),
            self.T,
            slack_penalty=o.nlp_slack_penalty,
            ocp_layout=self.plugin == "fatrop",
            terminal_value=self.terminal_value,
            derivative_functions=self.plugin == "ipopt",
            stage_margins=o.chance_on,
            agent_slots=self.agent_plans.slots,
            agent_stages=o.agent_stages,
            agent_midpoints=o.agent_midpoints,
            agent_penalty=o.agent_penalty_ratio * o.nlp_slack_penalty,
        )
        self._solver_options = solver_options(o, self.problem.equality)
        self.solver = self._solver_variant("cec")
        self._capped: tuple[float, Any, int] | None = None  # (deadline ms, solver, fatrop's iteration cap)
        self._watch: DeadlineWatch | None = None  # IPOPT's iteration callback under a deadline
        self._candidate_solver: Any = None  # built on the first candidate when candidate_iters caps them
        self._quadratic_solver: Any = None  # terminal=gpi: the same NLP with l_T, built on the first failed solve
        self._ms_per_iteration: float | None = None  # fatrop: the least CPU ms per iteration measured
        self.candidate_plans = CandidatePlanner(scenario, o)
        self.check = GuideCheck(scenario, self.cost, self.guide) if self.guide is not None and o.guide_check else None
        self.reset()

    def reset(self) -> None:
        super().reset()
        self.candidate_plans.reset()
        self._warm: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None  # x, lam_x, lam_g
        self._carry: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None  # a cut solve's last iterate
        self._agents: AgentStages | None = None  # this step's agent slots
        self._agent_params: np.ndarray | None = None  # and the NLP's parameters of them

    def warm_up(self, x0: np.ndarray, max_step_ms: float | None = None) -> None:
        """The start-up solve (uncapped); with a deadline, the solver capped for it is built here too."""
        super().warm_up(x0, max_step_ms)
        if max_step_ms is not None:
            self._capped_solver(max_step_ms)

    @property
    def capped_for(self) -> tuple[float, int] | None:
        """The deadline (ms) the capped solver is built for, with its iteration cap (fatrop's from the measured
        rate; IPOPT's is ``nlp_max_iter``, its wall time the cap); None until a deadline is met (:meth:`warm_up`
        builds it for the run's deadline)."""
        return None if self._capped is None else (self._capped[0], self._capped[2])

    @property
    def ms_per_iteration(self) -> float | None:
        """fatrop: the least CPU time per iteration measured so far (ms), which sets its iteration cap."""
        return self._ms_per_iteration

    @property
    def deadline_watch(self) -> DeadlineWatch | None:
        """IPOPT's iteration callback under a deadline (None without one, and for fatrop)."""
        return self._watch

    @property
    def has_warm_start(self) -> bool:
        """Whether the next solve starts from the last one's iterate and multipliers (not cold)."""
        return self._warm is not None

    def _capped_solver(self, max_step_ms: float) -> tuple[Any | None, int]:
        """The solver stopped within ``max_step_ms - NLP_STEP_RESERVE_MS`` (built once per deadline) and
        its iteration cap (fatrop; IPOPT: the usual ``nlp_max_iter``, its wall time is the cap)."""
        if self._capped is not None and self._capped[0] == max_step_ms:
            return self._capped[1:]
        cap_ms = max_step_ms - NLP_STEP_RESERVE_MS
        if cap_ms <= 0:  # no solve fits (the CLI refuses such deadlines): every step applies the previous plan
            self._capped = (max_step_ms, None, 0)
            return None, 0
        max_iter = self.options.nlp_max_iter
        if self.plugin == "ipopt":
            self._watch = DeadlineWatch(self.time_left_ms, self.problem.x.shape[0], self.problem.g.shape[0])
            # the watch stops it in time; IPOPT's own limit is the backstop
            solver = self._solver_variant("cec_capped", callback=self._watch, max_wall_time=1e-3 * max_step_ms)
        else:
            rate = self._ms_per_iteration or 0.1  # no solve measured yet (no warm_up): an assumed 0.1 ms
            max_iter = int(min(max_iter, max(1, cap_ms // (FATROP_ITERATION_MARGIN * rate))))
            solver = self._solver_variant("cec_capped", max_iter=max_iter)
        self._capped = (max_step_ms, solver, max_iter)
        return solver, max_iter

    def _solver_variant(
        self, name: str, problem: TrackingNLP | None = None, callback: Any = None, **plugin_options: Any
    ) -> Any:
        """A solver of ``problem`` (default the controller's NLP: the same variables and constraints) with the
        controller's solver options, ``plugin_options`` replacing some of the plugin's own; ``callback``: an
        iteration callback."""
        problem = self.problem if problem is None else problem
        opts = {**self._solver_options, "expand": problem.expand, **problem.solver_functions}
        if callback is not None:
            opts["iteration_callback"] = callback
        opts[self.plugin] = {**opts[self.plugin], **plugin_options}
        return ca.nlpsol(name, self.plugin, problem.nlp(), opts)

    def _candidate_cap(self) -> tuple[Any, int] | None:
        """The solver for candidate plans and its iteration cap, or None where they are not capped."""
        cap = self.options.candidate_iters
        if not cap or cap >= self.options.nlp_max_iter:
            return None
        if self._candidate_solver is None:
            self._candidate_solver = self._solver_variant("cec_candidate", max_iter=cap)
        return self._candidate_solver, cap

    def _with_quadratic_terminal(
        self, x0, lam_x, lam_g, k: int, e0: np.ndarray, window: np.ndarray, margins, status: str, iters: int
    ) -> tuple[str, int, tuple | None]:
        """``terminal=gpi``, a failed step: solved again with ``l_T`` in place of the value (that NLP and
        its solver built on first use); ``(status, iterations, solution or None)``."""
        if self._quadratic_solver is None:
            plain = dataclasses.replace(self.problem, terminal_value=None)
            self._quadratic_solver = self._solver_variant("cec_quadratic", plain)
        p = self._params(k, e0, window, margins)[:-1]  # without the value's stage
        r = self._solve_from(x0, lam_x, lam_g, p, solver=self._quadratic_solver)
        iters += max(r.iterations, 0)
        if r.solution is None:
            return f"{status}; with l_T: {r.status}", iters, None
        return f"{status}; solved with l_T", iters, r.solution

    def _initial_guess(
        self, e0: np.ndarray, window: np.ndarray, warm: tuple | None = None, guided: GuidePlan | None = None
    ) -> tuple[np.ndarray, np.ndarray | None, np.ndarray | None, np.ndarray, np.ndarray]:
        """Primal guess and multipliers: the last solution (``warm``, default the controller's) shifted by
        one step, else the feed-forward rollout; and that guess's ``E, U`` (the chance constraints' nominal).
        ``guided``: a guide's plan, which replaces the shifted errors and controls (the slacks and multipliers
        stay the shifted solution's), or the feed-forward rollout of a cold start."""
        P = self.problem
        warm = self._warm if warm is None else warm
        if warm is None:
            if guided is not None:
                E, U = guide_errors(guided, window, e0), np.array(guided.U, dtype=float)
            else:
                E, U = feedforward_guess(self.scenario, e0, window)
            return P.pack(E, U), None, None, E, U
        x, lam_x, lam_g = warm
        E, U, S = (shift_plan(a) for a in P.unpack(x))
        if guided is not None:
            E, U = guide_errors(guided, window, e0), np.array(guided.U, dtype=float)
            return P.pack(E, U, S), lam_x, lam_g, E, U
        reanchor_plan(E, e0)
        E[-1] = error_step(E[-2], U[-1], window[-2], window[-1], self.scenario.dt)
        return P.pack(E, U, S), lam_x, lam_g, E, U

    def solve(self, k: int, x: np.ndarray) -> Decision:
        P = self.problem
        window = self.scenario.reference_window(k, self.T + 1)
        e0 = window_error(x, window)
        guided = None if self.guide is None else self.guide.plan(k, x, self.T)
        x0, lam_x, lam_g, E0, U0 = self._initial_guess(e0, window, guided=guided)
        # a deadline cut goes on from here
        self._carry = None if lam_x is None or lam_g is None else (x0, lam_x, lam_g)
        H = self.candidate_plans
        near = H.observe(k, x, window, E0) if H.options.candidates_active else None
        margins = None if self.chance is None else self.chance.at_nominal(E0, U0, window)
        if self.agent_plans.on:  # the agents' slots of this step, about its initial guess
            self._agents = self.agent_plans.stages(self.agents, E0 + window)
            plans = self.agent_plans
            self._agent_params = parked(self._agents, plans.reach, plans.slots, x, plans.midpoints)
        first = self._solve_from(x0, lam_x, lam_g, self._params(k, e0, window, margins))
        status, iters, warm, objective = first.status, first.iterations, first.solution, first.objective
        cut_by = first.cut
        choice = step_extras(None, 1)
        # the incumbent stopped by a disc (blocked) is dropped for the classes' fresh nominals
        E_inc = None if warm is None or near is None else P.unpack(warm[0])[0]
        blocked = near is not None and E_inc is not None and H.stalled(E_inc, window, near)
        near = H.for_step(near, blocked)
        # under a deadline only IPOPT's candidates are solved, in what is left of the step (its watch stops them),
        # and none after the deadline cut the incumbent's solve (or left no time to start it)
        if (
            near is not None
            and self._warm is not None
            and (self._deadline is None or self._watch is not None and cut_by is None and self._solve_fits())
        ):
            incumbent = warm
            warm, iters, choice, chosen = self._candidates(k, x, e0, window, near, warm, E_inc, blocked, iters)
            if incumbent is None and warm is not None:
                status = f"{status}; another class solved"
            if chosen is not None:
                status = f"{status}; the chosen {chosen.status}"
                if chosen.cut is not None:  # marked as every step the deadline cut
                    cut_by = chosen.cut
        if warm is None and self.terminal_value is not None and self._deadline is None:
            # the value's solve failed (seen from far starts: IPOPT's iteration limit, cold): the same step with
            # l_T, whose solution (same variables, same constraints) is the next step's warm start for V's
            status, iters, warm = self._with_quadratic_terminal(x0, lam_x, lam_g, k, e0, window, margins, status, iters)
        if warm is None:
            # a failed iterate is never a warm start; one cut by the deadline is carried over
            self._warm = self._carry if first.cut is not None else None
            return self.fallback_decision(
                Failure.SOLVER if first.cut is None else Failure.DEADLINE, status, iterations=iters
            )
        self._warm = warm
        E, U, S = P.unpack(warm[0])
        plan = E + window
        extras = {"slack": float(S.sum()), "objective": objective, **choice}
        if guided is not None:
            tv = self.terminal_value
            terminal = None if tv is None else tv.at_stage(tv.stage(k))
            U = np.clip(U, self.u_min, self.u_max)
            extra = self._agent_cost()  # the agents' cost of both plans, where there are agents
            agents = {} if extra is None else {"extra": extra}
            verdict = None if self.check is None else self.check(k, x, window, U, guided, terminal, **agents)
            extras.update(
                guide_extras(self.cost, E0, U0, guided.X, plan, self.scenario.obstacle_centers, terminal, verdict)
            )
            if verdict is not None and verdict.applied is Applied.GUIDE:  # the refinement did not improve on it
                U, plan = np.clip(guided.U, self.u_min, self.u_max), np.asarray(guided.X, dtype=float)
        self.remember_plan(U)
        ag = self._agents
        if ag is not None and self.agent_plans.yields and ag.intrudes(x, U[0], self.scenario.dt):
            stopped = np.array([self.u_min[0], U[0, 1]])  # the first step drives into a predicted agent: stop
            plan = self.applied(k, x, stopped)
            U = self._plan_u if self._plan_u is not None else U
            extras["yielded"] = True
        if margins is not None:
            extras["margin_1"], extras["margin_T"] = margins.first_last()
        return Decision(
            u=U[0].copy(),
            status=status,
            cut_by=cut_by,
            iterations=iters,
            plan=plan,
            guide=None if guided is None else guided.X,
            extras=extras,
        )

    def applied(self, k: int, x: np.ndarray, u: np.ndarray) -> np.ndarray | None:
        """A shield applied ``u`` instead of this step's ``u_0``: the warm start becomes the plan that starts with
        ``u``, its errors rolled from the measured error, slacks and multipliers kept; returns its world states."""
        if self._warm is None:
            return None
        P, window = self.problem, self.scenario.reference_window(k, self.T + 1)
        xs, lam_x, lam_g = self._warm
        _, U, S = P.unpack(xs)
        U[0] = u
        E = applied_plan(window_error(x, window), U, window, self.scenario.dt)
        self._warm = (P.pack(E, U, S), lam_x, lam_g)
        self.remember_plan(U)
        return E + window

    def _feasible(self, g: np.ndarray) -> bool:
        """Whether constraint values ``g`` are within their bounds to ``FEASIBLE_TOL`` (the path rows are soft,
        so this says the plan follows the dynamics from ``e_0``, its slacks measuring what it violates)."""
        P = self.problem
        return bool(np.all(g >= P.lbg - FEASIBLE_TOL) and np.all(g <= P.ubg + FEASIBLE_TOL))

    def _solve_fits(self) -> bool:
        """Whether a capped solve may start now (always without a deadline): fatrop's, capped at the iterations
        of ``D - NLP_STEP_RESERVE_MS``, needs that much of the step left; IPOPT's, stopped by its watch, needs
        ``WATCHED_MIN_ITERATIONS`` of its iterations and ``NLP_STEP_RESERVE_MS`` (at most that much)."""
        if self._deadline is None:
            return True
        need = self._deadline.length_ms - NLP_STEP_RESERVE_MS
        if self._watch is not None:
            need = min(need, NLP_STEP_RESERVE_MS + WATCHED_MIN_ITERATIONS * (self._ms_per_iteration or 0.3))
        return self.time_left_ms() >= need

    def _params(self, k: int, e0: np.ndarray, window: np.ndarray, margins: StageMargins | None) -> np.ndarray:
        """The NLP's parameters at step ``k``: error, window, the chance margins, the agents' slots (this step's)
        and the terminal value's stage."""
        stage = None if self.terminal_value is None else self.terminal_value.stage(k)
        return self.problem.params(e0, window, margins, stage, self._agent_params)

    def _agent_cost(self):
        """The agents' cost of rolled-out plans (:meth:`AgentStages.plan_cost
        <mpc.controllers.agents.AgentStages.plan_cost>`) at this step's forecast, per metre at the agents' share of
        the candidate choice's penalty; None without agents."""
        ag = self._agents
        if ag is None:
            return None
        penalty = self.options.agent_penalty_ratio * self.problem.slack_penalty
        return lambda X: ag.plan_cost(X, penalty)

    def _solve_from(
        self,
        x0: np.ndarray,
        lam_x: np.ndarray | None,
        lam_g: np.ndarray | None,
        p: np.ndarray,
        candidate: bool = False,
        solver: Any = None,
    ) -> NLPSolve:
        """One NLP solve (its solution None if untrusted).  ``candidate``: a candidate plan's solve, capped at
        ``candidate_iters`` or stopped by the deadline (its iterate there is returned, marked ``cut``: the
        choice judges it by its rollout).  ``solver``: another solver of the same variables and
        constraints (default the controller's)."""
        P = self.problem
        args = {"x0": x0, "p": p, "lbx": P.lbx, "ubx": P.ubx, "lbg": P.lbg, "ubg": P.ubg}
        if lam_x is not None:
            args.update(lam_x0=lam_x, lam_g0=lam_g)
        solver = self.solver if solver is None else solver
        max_iter: int | None = None
        if self._deadline is not None:  # deadline mode: the capped solver, started only if its cap fits
            solver, max_iter = self._capped_solver(self._deadline.length_ms)
            if solver is None or not self._solve_fits():
                return NLPSolve("no time left for a solve", 0, None, cut=Cut.DEADLINE)
        capped = self._candidate_cap() if candidate and self._deadline is None else None
        if capped is not None:
            solver, max_iter = capped
        t0 = time.thread_time()  # the rate below: CPU time, which a preempted solve does not inflate
        if self._watch is not None:
            self._watch.after_ms = AFTER_SOLVE_MS + (CHOICE_MS if candidate else 0.0)
            self._watch.last = now_ms()
        sol = solver(**args)
        elapsed_ms = 1e3 * (time.thread_time() - t0)
        stats = solver.stats()
        status = solver_status(stats)
        iters = int(stats.get("iter_count", -1))
        xs = np.asarray(sol["x"]).ravel()
        if max_iter is None and iters > 0:
            rate = elapsed_ms / iters
            self._ms_per_iteration = rate if self._ms_per_iteration is None else min(self._ms_per_iteration, rate)
        finite = bool(np.all(np.isfinite(xs)))
        solution = (xs, np.asarray(sol["lam_x"]).ravel(), np.asarray(sol["lam_g"]).ravel())
        trusted, stopped = solver_outcome(stats)
        if capped is not None and finite and iters >= capped[1] and not trusted:
            return NLPSolve(f"candidate cut at {capped[1]} iterations", iters, solution, float(sol["f"]), capped=True)
        cut = self._deadline is not None and (
            stopped or (max_iter is not None and self.plugin == "fatrop" and iters >= max_iter)
        )
        if cut and candidate and finite:  # as a capped candidate: its iterate is judged by its rollout
            text = f"candidate cut by the deadline ({status})"
            return NLPSolve(text, iters, solution, float(sol["f"]), cut=Cut.DEADLINE)
        if cut and finite and self._feasible(np.asarray(sol["g"]).ravel()):
            # a plan the robot can follow: the best one so far
            return NLPSolve(f"{status}, feasible iterate", iters, solution, float(sol["f"]), cut=Cut.DEADLINE)
        if not trusted or not finite:
            if cut and finite:
                self._carry = solution
            return NLPSolve(status, iters, None, cut=Cut.DEADLINE if cut else None)
        return NLPSolve(status, iters, solution, float(sol["f"]))

    def _candidates(
        self,
        k: int,
        x: np.ndarray,
        e0: np.ndarray,
        window: np.ndarray,
        near: Nearby,
        warm: tuple | None,
        E_inc: np.ndarray | None,
        blocked: bool,
        iters: int,
    ) -> tuple[tuple | None, int, dict, NLPSolve | None]:
        """One solve per homotopy class of the nearby obstacles (:mod:`mpc.controllers.candidates`).

        ``warm``: the incumbent's solution (from the shifted plan; None if it failed), in the class its
        plan (errors ``E_inc``) passes; ``blocked``: that plan is stopped by a disc, so it is dropped (kept
        only should nothing else solve) and every class starts from its fresh nominal.  Otherwise each
        other class is warm-started from its own last solution, shifted, or from its fresh nominal (no
        multipliers) where it has none or that is blocked; with chance constraints its margins come from
        its own nominal.  The selector picks by the cost of the controls rolled
        out.  Returns ``(solution or None, iterations, extras, the chosen class's solve where it was cut, at
        candidate_iters or by the deadline, else None)``.
        """
        P, H = self.problem, self.candidate_plans
        solved, others = H.begin(near, x, window, None if blocked else E_inc, warm)
        cut: dict[Any, NLPSolve] = {}  # the classes whose solve stopped at candidate_iters or at the deadline
        for key in others:  # 1-4 candidates
            if not self._solve_fits():  # under a deadline: the rest wait (each class keeps its memory)
                break
            kept = None if blocked else H.memory.get(key)
            guess = self._initial_guess(e0, window, kept) if kept is not None else None
            if guess is None or H.stalled(guess[3], window, near):
                E, U = H.nominal(key, near, e0, window)
                guess = (P.pack(E, U), None, None, E, U)
            margins = None if self.chance is None else self.chance.at_nominal(guess[3], guess[4], window)
            r = self._solve_from(*guess[:3], self._params(k, e0, window, margins), candidate=True)
            iters += max(r.iterations, 0)
            if r.solution is not None:
                solved[key] = r.solution
                if r.capped or r.cut is not None:
                    cut[key] = r
        tv = self.terminal_value
        terminal = None if tv is None else tv.at_stage(tv.stage(k))
        # a plan cut short by the deadline is a candidate only if its rollout stays out of the discs
        early = frozenset(key for key, r in cut.items() if r.cut is not None)
        if solved:
            U_all = np.stack([P.unpack(sol[0])[1] for sol in solved.values()])
            key = H.finish(
                x, window, solved, U_all, self.cost, P.slack_penalty, terminal, drop=early, extra=self._agent_cost()
            )
            if key is not None:
                return solved[key], iters, step_extras(key, len(solved)), cut.get(key)
        H.memory.clear()
        return (warm, iters, step_extras(None, 1), None) if blocked else (None, iters, step_extras(None, 0), None)
