"""Exact CEC: the finite-horizon tracking problem as one CasADi NLP, solved by IPOPT (or fatrop).

Decision variables, stage-wise: errors ``E = (e_0..e_T)``, controls
``U = (u_0..u_{T-1})`` and obstacle slacks ``S >= 0``.  Parameters: the
measured error ``e_0`` and the reference window ``r_0..r_T`` (heading
unwrapped), so the NLP is built once per scenario and horizon and each step
only changes parameter values and the warm start.  With chance constraints
(``stage_margins``, :mod:`mpc.controllers.chance`) the stages' margins beyond
``margin`` are parameters too (``Md (n_obs, T)`` per disc, ``Mb (2, T)`` per
axis of the box), computed once per step at the nominal.

    min   sum_t gamma^t l(e_t, u_t) + gamma^T l_T(e_T) + rho * sum S
    s.t.  e_0 = e(x_k),   e_{t+1} = f(e_t + r_t, u_t) - r_{t+1}
          u_min <= u_t <= u_max
          ||p~_t + r_t - c_i||^2 - (radius_i + margin)^2 + s_{t,i} >= 0       t = 1..T
          workspace shrunk by the margin, softened by one slack per step     t = 1..T

The slacks make an exact (L1) penalty: for ``rho`` above the constraints'
multipliers the solution is the hard-constrained one whenever that exists,
and the NLP stays feasible when noise pushes the robot inside the margin.

With ``terminal="gpi"``, ``l_T(e_T)`` is replaced by the scenario's GPI value
``V(stage(k), e_T)`` (:mod:`mpc.controllers.terminal`: stage ``(k+T) mod P``, or ``min(k+T, N)``
on a finite horizon), a CasADi callback in an MX wrapper of the expanded SX problem; the stage
is one more (last) parameter.  A step whose solve with the value fails (seen from far starts, cold:
IPOPT's iteration limit) is solved again with ``l_T`` (the same variables and constraints; that NLP
built on first use) and marked ``solved with l_T``; its solution warm-starts the next step's solve
with the value.

Deadlines.  A deadline ``D`` gets a second solver built for it (in ``warm_up``, else on first
use).  IPOPT's has an iteration callback (:class:`DeadlineWatch`) that stops it before an
iteration not expected to end, with the step's wrap-up, by ``D`` plus the stated overhead (its
``max_wall_time``, fixed when CasADi builds the solver, stops only after an iteration has crossed
it, so it is the backstop at ``D``); fatrop's has the iterations that fit in
``D - NLP_STEP_RESERVE_MS`` at its measured rate.  A solve that does not fit in what
is left of the step is not started (fatrop: its whole cap; IPOPT: ``WATCHED_MIN_ITERATIONS``
iterations).  IPOPT's candidate plans are solved in what is left after the incumbent's solve,
each stopped by the watch; a cut one's iterate is judged by its rollout like any candidate's
(and dropped if that rollout enters a disc: a plan cut short is often one through it) and kept
as its class's warm start (the rest carries over); fatrop's are not solved under a deadline
(each would need its own cap).  A solve that hits its cap is marked ``cut_by = deadline``;
its iterate is the step's plan if it meets every constraint (the dynamics
from ``e_0``: the path rows are soft) to ``FEASIBLE_TOL``, the best plan so far; otherwise
the step applies the previous plan's next control and the cut iterate is the next step's
warm start (the work carries over).

Candidate plans (:mod:`mpc.controllers.homotopy`): each class besides the incumbent is one more
solve, from its own kept plan or a fresh nominal (no multipliers: the long solves).  With
``candidate_iters`` those solves go through a third solver capped at that many iterations; a
candidate stopped there is still a candidate (the choice judges every class by its controls rolled
out through the dynamics, not by the solver's status) and its iterate is the class's warm start
for the next step, so the work carries over.  A chosen cut candidate is marked in the status.

Layout.  The vector is ordered stage-wise, ``[x_0, v_0, x_1, v_1, ..., x_T]``
with stage state ``x_t = e_t``, and the constraints follow the same order: each
stage's dynamics ("gap closing") rows, then its path rows.  Without the OCP
layout the stage control is ``v_t = (u_t, s_t)`` with ``s_t`` the slacks of step
``t + 1``, so the path rows of step ``t`` use ``s_{t-1}``.  With ``ocp_layout=True``
(what fatrop needs to detect the structure and solve it by a Riccati recursion)
every stage's constraints depend on that stage's variables only: the slacks are
controls of the stage they soften, ``v_0 = u_0``, ``v_t = (u_t, s_t)`` for
``0 < t < T``, and the last stage has ``s_T`` after ``x_T`` (a control of its own,
fatrop allows other dimensions at the last stage), i.e. ``[..., x_T, s_T]``.
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass
from typing import Any, ClassVar

import casadi as ca
import numpy as np

from ..cost import TrackingCost
from ..dynamics import error_step
from ..options import option
from ..scenario import Scenario
from ..shield import ShieldOptions
from .base import Controller, Decision, Failure
from .budget import (
    AFTER_SOLVE_MS,
    CHOICE_MS,
    DEADLINE_OVERHEAD_MS,
    FATROP_ITERATION_MARGIN,
    ITERATION_MARGIN,
    NLP_STEP_RESERVE_MS,
    WATCHED_MIN_ITERATIONS,
    Cut,
    now_ms,
)
from .chance import MARGIN_EXTRAS, ChanceModel, ChanceOptions, StageMargins, margin_summary
from .guide import GUIDE_EXTRAS, GuideOptions, GuidePlan, guide_errors, guide_extras, resolve_guide
from .homotopy import CANDIDATE_EXTRAS, CandidateOptions, HomotopyPlanner, Nearby, step_extras
from .terminal import TerminalOptions, resolve_terminal
from .warmstart import applied_plan, feedforward_guess, reanchor_plan, shift_plan, window_error

#: IPOPT's return statuses of a solve it trusts, and of one stopped by a limit of time (the deadline): the one
#: place its status text is read (:func:`solver_outcome`)
TRUSTED_STATUSES = {"Solve_Succeeded", "Solved_To_Acceptable_Level"}
DEADLINE_STATUSES = {"Maximum_WallTime_Exceeded", "Maximum_CpuTime_Exceeded", "User_Requested_Stop"}
#: a solve cut by the deadline whose iterate meets every constraint to this is used as the step's plan
FEASIBLE_TOL = 1e-6


class DeadlineWatch(ca.Callback):
    """IPOPT's iteration callback in deadline mode: asks IPOPT to stop (``User_Requested_Stop``) once the
    next iteration is not expected to fit, judged by the last one's wall time (IPOPT's own
    ``max_wall_time`` stops only after an iteration has crossed it)."""

    def __init__(self, time_left_ms: Any, n_x: int, n_g: int):
        ca.Callback.__init__(self)
        self._time_left_ms, self._n_x, self._n_g = time_left_ms, n_x, n_g
        self.last = 0.0  # now_ms() of the solve's start, then of the last iteration
        self.after_ms = AFTER_SOLVE_MS  # what the step needs after IPOPT stops
        self.construct("deadline_watch", {})

    def get_n_in(self):
        return ca.nlpsol_n_out()

    def get_n_out(self):
        return 1

    def get_name_in(self, i):
        return ca.nlpsol_out(i)

    def get_name_out(self, i):
        return "ret"

    def get_sparsity_in(self, i):
        n = {"x": self._n_x, "lam_x": self._n_x, "g": self._n_g, "lam_g": self._n_g, "f": 1}.get(ca.nlpsol_out(i))
        return ca.Sparsity(0, 0) if n is None else ca.Sparsity.dense(n, 1)

    def has_eval_buffer(self):
        return True  # the iterate is not read: no conversions

    def eval_buffer(self, arg, res):
        now = now_ms()
        iteration_ms, self.last = now - self.last, now
        stop = self._time_left_ms() + DEADLINE_OVERHEAD_MS < ITERATION_MARGIN * iteration_ms + self.after_ms
        np.frombuffer(res[0], dtype=np.float64)[0] = float(stop)
        return 0


@dataclass(frozen=True)
class NLPSolve:
    """What one NLP solve gave."""

    status: str  #: the solver's status, or what was done instead (the step's status text builds on it)
    iterations: int  #: solver iterations (0: not started)
    solution: tuple | None  #: ``(x, lam_x, lam_g)``, or None where it is not to be used
    objective: float = float("nan")  #: the NLP's objective at ``solution``
    cut: Cut | None = None  #: the deadline stopped the solve (or left no time to start it)
    capped: bool = False  #: a candidate's iterate returned at ``candidate_iters``


@dataclass
class TrackingNLP:
    """The NLP's symbolic pieces and index layout, for any horizon ``T``."""

    scenario: Scenario
    T: int
    terminal: bool = True
    slack_penalty: float = 1e3
    ocp_layout: bool = False
    terminal_value: Any = None  # a TerminalValue: V(stage, e_T) replaces l_T (the stage is the last parameter)
    stage_margins: bool = False  # chance constraints: per-stage margins beyond safety_margin as parameters
    derivative_functions: bool = False  # with terminal_value: the solver takes grad_f and hess_lag functions
    #: the solver's options this NLP needs (its derivative functions), empty for the plain NLP
    solver_functions: dict = dataclasses.field(default_factory=dict, init=False, repr=False, compare=False)

    def __post_init__(self):
        sc, T = self.scenario, self.T
        cost = TrackingCost.from_weights(sc.cost)
        n_obs = len(sc.obstacles)
        ns = self.n_slack = n_obs + 1  # one per obstacle plus one for the box, per step t = 1..T
        X = [ca.SX.sym(f"x{t}", 3) for t in range(T + 1)]
        if self.ocp_layout:  # v_0 = u_0, v_t = (u_t, s_t), and the last stage's slacks s_T after x_T
            V = [ca.SX.sym("v0", 2)] + [ca.SX.sym(f"v{t}", 2 + ns) for t in range(1, T)]
            S_T = ca.SX.sym(f"s{T}", ns)
        else:  # v_t = (u_t, s_{t+1})
            V = [ca.SX.sym(f"v{t}", 2 + ns) for t in range(T)]
        e0 = ca.SX.sym("e0", 3)
        Rw = ca.SX.sym("R", 3, T + 1)
        # chance constraints: per stage t = 1..T, each disc's and each axis's margin beyond the floor
        Md, Mb = ca.SX.sym("Md", n_obs, T), ca.SX.sym("Mb", 2, T)
        m = sc.safety_margin
        xmin, xmax, ymin, ymax = sc.limits.workspace
        g, lbg, ubg, equality = [], [], [], []

        def slack(t):  # the slacks of stage t >= 1's path rows
            if not self.ocp_layout:
                return V[t - 1][2:]
            return S_T if t == T else V[t][2:]

        def rows(expr, lo, hi):
            n = expr.shape[0]
            g.append(expr)
            lbg.append(np.broadcast_to(lo, n))
            ubg.append(np.broadcast_to(hi, n))
            equality.extend([lo == hi] * n)

        def path(t):  # obstacle and box rows of stage t >= 1, softened by that stage's slacks
            px, py = X[t][0] + Rw[0, t], X[t][1] + Rw[1, t]
            sig = slack(t)
            if self.stage_margins:
                obs = [
                    (px - o.center[0]) ** 2 + (py - o.center[1]) ** 2 - (o.radius + m + Md[i, t - 1]) ** 2 + sig[i]
                    for i, o in enumerate(sc.obstacles)
                ]
                lo_x, hi_x = (xmin + m) + Mb[0, t - 1], (xmax - m) - Mb[0, t - 1]
                lo_y, hi_y = (ymin + m) + Mb[1, t - 1], (ymax - m) - Mb[1, t - 1]
            else:  # the graph of a fixed margin, exactly as without chance constraints
                obs = [
                    (px - o.center[0]) ** 2 + (py - o.center[1]) ** 2 - (o.radius + m) ** 2 + sig[i]
                    for i, o in enumerate(sc.obstacles)
                ]
                lo_x, hi_x, lo_y, hi_y = xmin + m, xmax - m, ymin + m, ymax - m
            sb = sig[n_obs]
            box = [px - lo_x + sb, hi_x - px + sb, py - lo_y + sb, hi_y - py + sb]
            rows(ca.vertcat(*obs, *box), 0.0, np.inf)

        J = 0
        for t in range(T):  # graph construction, once per build: not a hot path
            e, u = X[t], V[t][:2]
            J += sc.cost.gamma**t * cost.stage(e, u) + self.slack_penalty * ca.sum1(slack(t + 1))
            rows(X[t + 1] - error_step(e, u, Rw[:, t], Rw[:, t + 1], sc.dt), 0.0, 0.0)
            if t == 0:
                rows(e - e0, 0.0, 0.0)
            else:
                path(t)
        path(T)
        if self.terminal and self.terminal_value is None:
            J += sc.cost.gamma**T * cost.terminal(X[T])
        self.x = ca.vertcat(*[z for t in range(T) for z in (X[t], V[t])], X[T], *([S_T] if self.ocp_layout else []))
        self._iT = self.x.shape[0] - (ns if self.ocp_layout else 0) - 3  # where e_T starts
        self.p = ca.vertcat(e0, ca.vec(Rw), *((ca.vec(Md), ca.vec(Mb)) if self.stage_margins else ()))
        self.f = J
        self.g = ca.vertcat(*g)
        self.expand = True
        if self.terminal_value is not None:
            self._with_terminal_value(sc.cost.gamma**T)
        self.lbg = np.concatenate(lbg).astype(float)
        self.ubg = np.concatenate(ubg).astype(float)
        self.equality = equality
        lim, inf = sc.limits, np.full((T + 1, 3), np.inf)
        self.lbx = self.pack(-inf, np.tile(lim.u_min, (T, 1)), np.zeros((T, ns)))
        self.ubx = self.pack(inf, np.tile(lim.u_max, (T, 1)), np.full((T, ns), np.inf))

    def _with_terminal_value(self, weight: float) -> None:
        """``f += weight V(stage, e_T)``, the stage one more parameter, ``V`` a callback (:mod:`.terminal`).

        With ``derivative_functions`` (IPOPT) the NLP stays SX, the value a call node, and the solver gets
        the objective's gradient and the Lagrangian's Hessian as SX functions: the tracking part's by
        CasADi, ``V``'s gradient and 3x3 Hessian (callbacks) added at ``e_T``'s place.  Otherwise (fatrop,
        whose interface takes no such functions) the tracking NLP stays one expanded SX function each for
        ``f`` and ``g``, called from an MX graph that adds the value, differentiated through the
        callback's own derivative callbacks (docs/design.md: the first path's Hessian is ~15x cheaper)."""
        x: Any = self.x  # SX here; the fatrop path makes them MX
        p: Any = self.p
        iT, n = self._iT, x.shape[0]
        if not self.derivative_functions:
            f_sx, g_sx = ca.Function("f_track", [x, p], [self.f]), ca.Function("g_track", [x, p], [self.g])
            xm, pm = ca.MX.sym("x", x.shape[0]), ca.MX.sym("p", p.shape[0] + 1)
            self._callbacks = (self.terminal_value.casadi_function(),)
            self.x, self.p = xm, pm
            self.f = f_sx(xm, pm[:-1]) + weight * self._callbacks[0](xm[iT : iT + 3], pm[-1])
            self.g = g_sx(xm, pm[:-1])
            self.expand = False  # a callback cannot be expanded into SX
            return
        value, gradient, hessian = self._callbacks = self.terminal_value.casadi_callbacks()
        stage = ca.SX.sym("stage")
        e_T = x[iT : iT + 3]
        f_track = self.f
        self.f = f_track + weight * value(e_T, stage)
        grad = ca.gradient(f_track, x)
        grad[iT : iT + 3] += weight * gradient(e_T, stage)
        lam_f, lam_g = ca.SX.sym("lam_f"), ca.SX.sym("lam_g", self.g.shape[0])
        H = ca.hessian(lam_f * f_track + ca.dot(lam_g, self.g), x)[0]
        block = ca.SX(n, n)
        block[iT : iT + 3, iT : iT + 3] = lam_f * weight * hessian(e_T, stage)
        p_stage = ca.vertcat(p, stage)
        self.p = p_stage
        self.solver_functions = {
            "grad_f": ca.Function("grad_f", [x, p_stage], [self.f, grad]),
            "hess_lag": ca.Function("hess_lag", [x, p_stage, lam_f, lam_g], [ca.triu(H + block)]),
            # the multipliers of x and p at the solution would differentiate through the callback
            "no_nlp_grad": True,
            "calc_lam_p": False,
        }

    def nlp(self) -> dict:
        return {"x": self.x, "p": self.p, "f": self.f, "g": self.g}

    def pack(self, E: np.ndarray, U: np.ndarray, S: np.ndarray | None = None) -> np.ndarray:
        """Flatten ``E (T+1, 3)``, ``U (T, 2)``, ``S (T, n_slack)`` (slacks of steps 1..T) into the vector."""
        T = self.T
        S = np.zeros((T, self.n_slack)) if S is None else np.asarray(S, dtype=float)
        if not self.ocp_layout:
            return np.concatenate([np.hstack([E[:T], U, S]).ravel(), E[T]])
        return np.concatenate([E[0], U[0], np.hstack([E[1:T], U[1:], S[: T - 1]]).ravel(), E[T], S[T - 1]])

    def unpack(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``E (T+1, 3)``, ``U (T, 2)``, ``S (T, n_slack)`` of a decision vector."""
        x = np.asarray(x, dtype=float).ravel()
        T, width = self.T, 5 + self.n_slack
        if not self.ocp_layout:
            stages = x[: T * width].reshape(T, width)
            return np.vstack([stages[:, :3], x[T * width :]]), stages[:, 3:5], stages[:, 5:]
        inner = x[5 : 5 + (T - 1) * width].reshape(T - 1, width)
        last = x[5 + (T - 1) * width :]
        E = np.vstack([x[:3], inner[:, :3], last[:3]])
        return E, np.vstack([x[3:5], inner[:, 3:5]]), np.vstack([inner[:, 5:], last[3:]])

    @staticmethod
    def params(
        e0: np.ndarray, window: np.ndarray, margins: StageMargins | None = None, stage: int | None = None
    ) -> np.ndarray:
        """The parameter vector: ``margins`` (chance constraints) exactly when built with ``stage_margins``;
        ``stage``, the terminal value's stage, exactly when built with ``terminal_value`` (it comes last)."""
        parts = [e0, np.ravel(window)]
        if margins is not None:
            # casadi's vec is column-major: Md (n_obs, T) and Mb (2, T) are margins.discs and .box, (T, .) row-major
            parts += [margins.discs.ravel(), margins.box.ravel()]
        if stage is not None:
            parts.append(np.array([float(stage)]))
        return np.concatenate(parts)


def solver_status(stats: dict) -> str:
    """IPOPT's status word; fatrop's integer code mapped onto the same words where it succeeded."""
    status = stats.get("return_status", "unknown")
    if isinstance(status, str):
        return status
    return "Solve_Succeeded" if stats.get("success") else f"fatrop_status_{status}"


def solver_outcome(stats: dict) -> tuple[bool, bool]:
    """``(trusted, stopped by a time limit)`` of a solve's statistics: the one place the solver's status
    text is read (IPOPT reports its outcome as a word; fatrop as a success flag, and is never stopped by time)."""
    status = solver_status(stats)
    return status in TRUSTED_STATUSES, status in DEADLINE_STATUSES


@dataclass(frozen=True)
class NLPOptions(TerminalOptions, ChanceOptions, CandidateOptions, GuideOptions, ShieldOptions):
    """Options of :class:`NonlinearMPC`: the NLP and its solver, and the groups it inherits (candidate plans on)."""

    GROUP: ClassVar[str] = "exact CEC"
    ALIASES: ClassVar[dict[str, str]] = {"slack_penalty": "nlp_slack_penalty"}

    plugin: str = option(
        "ipopt",
        "'ipopt' (general sparse KKT, MUMPS) or 'fatrop' (Riccati over the stages)",
        choices=("ipopt", "fatrop"),
    )
    max_iter: int = option(100, "interior-point iterations allowed per solve", minimum=1)
    tol: float = option(1e-6, "the interior-point solver's convergence tolerance", minimum=0.0, exclusive=True)
    nlp_slack_penalty: float = option(
        1e3,
        "exact-penalty weight per unit of slack: the disc rows' in squared metres (||p - c||^2 >= R^2), the box "
        "rows' in metres",
        minimum=0.0,
        exclusive=True,
    )
    candidate_iters: int = option(
        0,
        "iterations allowed to each class besides the incumbent (0: max_iter); a candidate "
        "stopped there is judged by its rollout like the others and goes on from its iterate next step",
        minimum=0,
    )

    @classmethod
    def group_of(cls, name: str) -> str:
        return "candidate plans" if name == "candidate_iters" else super().group_of(name)

    def validate(self) -> None:
        super().validate()
        self.inert("candidate_iters", self.candidates_active, "without candidate plans", "set candidates=true")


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
        self.problem = TrackingNLP(
            o.planning_scenario(scenario),
            self.T,
            slack_penalty=o.nlp_slack_penalty,
            ocp_layout=self.plugin == "fatrop",
            terminal_value=self.terminal_value,
            derivative_functions=self.plugin == "ipopt",
            stage_margins=o.chance_on,
        )
        common = {"print_time": False, "error_on_fail": False}
        opts: dict[str, Any]
        if self.plugin == "ipopt":
            opts = {
                **common,
                "ipopt": {
                    "print_level": 0,
                    "sb": "yes",
                    "max_iter": o.max_iter,
                    "tol": o.tol,
                    "acceptable_tol": 1e-4,
                    "warm_start_init_point": "yes",
                    "warm_start_bound_push": 1e-6,
                    "warm_start_mult_bound_push": 1e-6,
                    "mu_init": 1e-3,
                    # the adaptive barrier takes fewer iterations from a warm start; the problem is
                    # well scaled, so IPOPT's and MUMPS's scaling passes cost time and buy nothing
                    # (measured: docs/design.md)
                    "mu_strategy": "adaptive",
                    "nlp_scaling_method": "none",
                    "mumps_permuting_scaling": 0,
                    "mumps_scaling": 0,
                },
            }
        else:
            opts = {
                **common,
                "structure_detection": "auto",
                "equality": self.problem.equality,
                "fatrop": {"print_level": 0, "max_iter": o.max_iter, "tol": o.tol, "mu_init": 1e-3},
            }
        self._solver_options = opts
        self.solver = self._solver_variant("cec")
        self._capped: tuple[float, Any, int] | None = None  # (deadline ms, solver, fatrop's iteration cap)
        self._watch: DeadlineWatch | None = None  # IPOPT's iteration callback under a deadline
        self._candidate_solver: Any = None  # built on the first candidate when candidate_iters caps them
        self._quadratic_solver: Any = None  # terminal=gpi: the same NLP with l_T, built on the first failed solve
        self._ms_per_iteration: float | None = None  # fatrop: the least CPU ms per iteration measured
        self.homotopy = HomotopyPlanner(scenario, o)
        self.reset()

    def reset(self) -> None:
        super().reset()
        self.homotopy.reset()
        self._warm: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None  # x, lam_x, lam_g
        self._carry: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None  # a cut solve's last iterate

    def warm_up(self, x0: np.ndarray, max_step_ms: float | None = None) -> None:
        """The start-up solve (uncapped); with a deadline, the solver capped for it is built here too."""
        super().warm_up(x0, max_step_ms)
        if max_step_ms is not None:
            self._capped_solver(max_step_ms)

    def _capped_solver(self, max_step_ms: float) -> tuple[Any | None, int]:
        """The solver stopped within ``max_step_ms - NLP_STEP_RESERVE_MS`` (built once per deadline) and
        its iteration cap (fatrop; IPOPT: the usual ``max_iter``, its wall time is the cap)."""
        if self._capped is not None and self._capped[0] == max_step_ms:
            return self._capped[1:]
        cap_ms = max_step_ms - NLP_STEP_RESERVE_MS
        if cap_ms <= 0:  # no solve fits (the CLI refuses such deadlines): every step applies the previous plan
            self._capped = (max_step_ms, None, 0)
            return None, 0
        max_iter = self.options.max_iter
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
        if not cap or cap >= self.options.max_iter:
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
        stay the shifted solution's)."""
        P = self.problem
        warm = self._warm if warm is None else warm
        if warm is None:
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
        guided = None if self.guide is None or self._warm is None else self.guide.plan(k, x, self.T)
        x0, lam_x, lam_g, E0, U0 = self._initial_guess(e0, window, guided=guided)
        # a deadline cut goes on from here
        self._carry = None if lam_x is None or lam_g is None else (x0, lam_x, lam_g)
        H = self.homotopy
        near = H.observe(k, x, window, E0) if H.options.candidates_active else None
        margins = None if self.chance is None else self.chance.at_nominal(E0, U0, window)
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
        self.remember_plan(U)
        extras = {"slack": float(S.sum()), "objective": objective, **choice}
        if guided is not None:
            tv = self.terminal_value
            terminal = None if tv is None else tv.at_stage(tv.stage(k))
            extras.update(
                guide_extras(self.cost, E0, U0, guided.X, E + window, self.scenario.obstacle_centers, terminal)
            )
        if margins is not None:
            extras["margin_1"], extras["margin_T"] = margins.first_last()
        return Decision(u=U[0].copy(), status=status, cut_by=cut_by, iterations=iters, plan=E + window, extras=extras)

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
        """The NLP's parameters at step ``k``: error, window, the chance margins and the terminal value's stage."""
        stage = None if self.terminal_value is None else self.terminal_value.stage(k)
        return self.problem.params(e0, window, margins, stage)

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
        """One solve per homotopy class of the nearby obstacles (:mod:`mpc.controllers.homotopy`).

        ``warm``: the incumbent's solution (from the shifted plan; None if it failed), in the class its
        plan (errors ``E_inc``) passes; ``blocked``: that plan is stopped by a disc, so it is dropped (kept
        only should nothing else solve) and every class starts from its fresh nominal.  Otherwise each
        other class is warm-started from its own last solution, shifted, or from its fresh nominal (no
        multipliers) where it has none or that is blocked; with chance constraints its margins come from
        its own nominal.  The selector picks by the cost of the controls rolled
        out.  Returns ``(solution or None, iterations, extras, the chosen class's solve where it was cut, at
        candidate_iters or by the deadline, else None)``.
        """
        P, H = self.problem, self.homotopy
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
            key = H.finish(x, window, solved, U_all, self.cost, P.slack_penalty, terminal, drop=early)
            if key is not None:
                return solved[key], iters, step_extras(key, len(solved)), cut.get(key)
        H.memory.clear()
        return (warm, iters, step_extras(None, 1), None) if blocked else (None, iters, step_extras(None, 0), None)
