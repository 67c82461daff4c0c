"""The convex CEC's options, by concern: the QP and its strategy, OSQP's settings, the step budget.

:class:`ConvexOptions` is what ``osqp``, ``osqp-sqp``, ``cvxpy`` and ``qpsolvers:*`` take: these groups
and the candidate plans' (:class:`~mpc.controllers.candidates.CandidateOptions`), the chance constraints'
(:class:`~mpc.controllers.chance.ChanceOptions`), the terminal value's
(:class:`~mpc.controllers.terminal.TerminalOptions`) and the moving agents'
(:class:`~mpc.controllers.agents.AgentOptions`).  Why each default: docs/design.md, "Convex CEC".
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

from ...errors import OptionError
from ...options import Options, option
from ..agents import AgentOptions
from ..candidates import CandidateOptions
from ..chance import ChanceOptions
from ..guide import GuideOptions
from ..shield import ShieldOptions
from ..terminal import TerminalOptions


@dataclass(frozen=True)
class OSQPSettings(Options):
    """OSQP's own settings (``backend="osqp"``); the other backends have theirs at their defaults."""

    GROUP: ClassVar[str] = "QP solver (OSQP)"
    #: old names, read with a warning naming the new one until 0.3.0 (``max_iter`` is the NLP's nlp_max_iter too)
    ALIASES: ClassVar[dict[str, str]] = {"max_iter": "qp_max_iter"}

    eps_abs: float | None = option(None, "OSQP's absolute tolerance; None: 1e-3 for RTI, 1e-6 for SQP", minimum=0.0)
    eps_rel: float | None = option(None, "OSQP's relative tolerance; None: 1e-3 for RTI, 1e-6 for SQP", minimum=0.0)
    qp_max_iter: int = option(4000, "OSQP iterations per QP", minimum=1)
    polish: bool = option(False, "OSQP's solution polishing")
    check_termination: int = option(5, "OSQP iterations between termination checks", minimum=0)
    adaptive_rho_interval: int = option(
        25, "OSQP iterations between step-size updates (0: time-based, not reproducible)", minimum=0
    )
    adaptive_rho_tolerance: float | None = option(
        None,
        "OSQP updates rho when its estimate is this factor off; None: 5 for RTI, 20 for the accurate solves",
        minimum=1.0,
    )
    scaling: int = option(0, "OSQP's Ruiz equilibration passes", minimum=0)
    cold_eps: float = option(
        1e-5, "OSQP tolerances of the accurate solves (cold starts, converged RTI steps)", minimum=0.0
    )


@dataclass(frozen=True)
class StepBudgetOptions(Options):
    """What one control step may spend (mpc.controllers.budget); off by default."""

    GROUP: ClassVar[str] = "step budget"

    # off by default: on (e.g. 4 QPs, 600 iterations) the held-out figure-eight collides once and the default
    # scenario's seed 11 costs +1.1 % (docs/design.md, "Bounded steps and deadlines")
    step_qps: int = option(
        0,
        "QPs per control step in all (RTI, converged re-solve, cold start, candidates); "
        "the rest carries over to the next step; 0: unbounded",
        minimum=0,
    )
    step_iters: int = option(0, "OSQP iterations per control step in all; 0: unbounded", minimum=0)


@dataclass(frozen=True)
class ConvexOptions(
    StepBudgetOptions,
    OSQPSettings,
    TerminalOptions,
    ChanceOptions,
    CandidateOptions,
    GuideOptions,
    AgentOptions,
    ShieldOptions,
):
    """Options of :class:`~mpc.controllers.qp.ConvexMPC`: the QP and its strategy, and the groups it inherits."""

    GROUP: ClassVar[str] = "convex CEC"
    #: the old name, read with a warning naming the new one until 0.3.0 (the NLP's is nlp_slack_penalty, per
    #: squared metre: another weight)
    ALIASES: ClassVar[dict[str, str]] = {"slack_penalty": "qp_slack_penalty"}

    # off for the QP: on, the default scenario cost +2.6 % and 3 collisions in 100 seeds (docs/design.md,
    # "Candidate plans"); on for IPOPT/fatrop
    candidates: bool = option(False, "one per side of each nearby disc, the cheapest rolled out kept")
    # on for the QP, whose half-spaces are built at the nominal's points (docs/design.md, "Candidate plans"); off
    # for IPOPT, whose constraints are exact
    skirt: bool = option(
        True,
        "a fresh nominal whose way runs into a disc turns along its edge on the class's side",
    )

    sqp_iters: int = option(1, "QPs per step: 1 is a real-time iteration, more iterate towards convergence", minimum=1)
    sqp_tol: float = option(1e-6, "SQP stops when the damped step's largest entry is below this", minimum=0.0)
    backend: str = option("osqp", "'osqp' (OSQP directly), 'cvxpy' (the cvxpy model), or a qpsolvers solver name")
    qp_slack_penalty: float = option(
        1e4, "exact-penalty weight per metre of obstacle or workspace violation", minimum=0.0, exclusive=True
    )
    heading_reg: float = option(
        1e-3, "proximal weight on each heading (makes P positive definite)", minimum=0.0, exclusive=True
    )
    v_floor: float = option(
        0.05, "stages planned slower than this get the heading Jacobian of v = v_floor (0: exact)", minimum=0.0
    )
    accept_inaccurate: bool = option(True, "trust a 'solved inaccurate' answer (osqp, cvxpy; still range-checked)")
    bound_tol: float = option(1e-2, "controls or slacks further than this outside their bounds: rejected", minimum=0.0)
    cold_iters: int = option(
        30, "most QPs per phase of a cold start and per converged RTI step (0: a cold start is one plain QP)", minimum=0
    )
    cold_tol: float = option(
        1e-4, "cold starts and converged RTI steps stop when the damped step's largest entry is below this", minimum=0.0
    )
    # 8: every disc of every static suite family has a row of its own at every stage (the most, field's, is 8); the
    # warehouse's 50 get 8 each (docs/design.md, "Moving agents")
    disc_slots: int = option(
        8,
        "half-space rows per stage for the static discs: where a scenario has more, each stage's are its "
        "nearest discs (0: every disc at every stage)",
        minimum=0,
    )
    rti_step_limit: float = option(
        0.4,
        "RTI: a QP moving u_0 further than this from its nominal iterates that step to convergence (0: never)",
        minimum=0.0,
    )

    def validate(self) -> None:
        super().validate()
        if self.backend == "cvxpy":
            if self.terminal != "quadratic":
                raise OptionError(
                    f"terminal: '{self.terminal}' needs the osqp or a qpsolvers backend (the cvxpy model builds its "
                    "own terminal cost)"
                )
            for name in ("candidates", "unblock"):
                if getattr(self, name):
                    raise OptionError(
                        f"{name}: the cvxpy backend builds its own half-spaces, not a class's sided ones; use "
                        f"another backend or {name}=false"
                    )
        osqp = self.backend == "osqp"
        self.inert(
            tuple(name for name, _, _ in OSQPSettings.help()), osqp, f"with backend={self.backend}", "use backend=osqp"
        )
        self.inert("step_iters", osqp, f"with backend={self.backend} (it counts OSQP's iterations)", "use step_qps")
        self.inert("accept_inaccurate", self.backend in ("osqp", "cvxpy"), f"with backend={self.backend}", "drop it")
        self.inert("rti_step_limit", self.sqp_iters == 1, "with sqp_iters > 1 (it is the RTI's)", "drop it")
        self.inert("sqp_tol", self.sqp_iters > 1, "with sqp_iters=1 (one QP a step)", "set sqp_iters > 1")
