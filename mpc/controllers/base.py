"""The one interface every controller implements, its typed step result, and the shared fallback rule.

A controller is built for a scenario (``Controller(scenario, **options)``),
then called once per step with the step index and the measured state.  It
returns a :class:`Decision`: the control to apply, what the step was (trusted, cut short by
the deadline or the budget, or a fallback and why), and, for MPCs, the predicted plan.  Solver
failures are reported in the decision, never raised: the controller applies
:meth:`Controller.fallback` (the next control of its last trusted plan, else a stop) and says so
in typed fields (:class:`Failure`, :class:`Fallback`, :class:`~mpc.controllers.budget.Cut`); the
solver's own status stays in ``Decision.status`` as text, for the record only: no code branches on it.

**Start-up and deadlines.**  The simulator calls :meth:`Controller.warm_up` with the
initial state after :meth:`Controller.reset` and before step 0, outside the step timing:
step 0's decision is computed there (a cold, convergent solve) and returned by the first
call, so no control step pays for the start-up.  With ``max_step_ms = D`` a controller that
``honours_deadline`` is given the step's :class:`~mpc.controllers.budget.Deadline`
(:meth:`Controller.time_left_ms`) and returns within ``D`` plus
:data:`~mpc.controllers.budget.DEADLINE_OVERHEAD_MS` the best plan it trusts by then; any
other controller's answer is discarded after an overrun (it falls back).
"""

from __future__ import annotations

import enum
from abc import ABC, abstractmethod
from dataclasses import dataclass, field
from typing import Any, ClassVar

import numpy as np

from ..agents.world import AgentSnapshot
from ..cost import TrackingCost
from ..options import Options as BaseOptions
from ..scenario import Scenario
from .budget import DEADLINE_OVERHEAD_MS, Cut, Deadline, now_ms, time_left_ms

__all__ = ["DEADLINE_OVERHEAD_MS", "Controller", "Cut", "Decision", "Failure", "Fallback", "FallbackKind"]


class Failure(enum.StrEnum):
    """Why a step's solver answer was not applied (the step applied a :class:`Fallback` instead)."""

    SOLVER = "solver"  #: the solver reported that it did not solve the problem (its status says how)
    REJECTED = "rejected"  #: an answer came, but non-finite or outside the control (or slack) bounds
    ERROR = "error"  #: the solver raised an exception
    OVERRUN = "overrun"  #: the answer came after the step's deadline, from a solver that cannot be stopped
    DEADLINE = "deadline"  #: the deadline stopped the solve before it had a plan to trust
    BUDGET = "budget"  #: the step's QP or iteration budget ran out before a plan to trust
    STATE = "state"  #: the measured state was not finite
    BLOCKED = "blocked"  #: candidate plans: the plan is stopped by a disc and no candidate solved


class FallbackKind(enum.StrEnum):
    """What a step applied when its solver's answer was not used."""

    PREVIOUS_PLAN = "previous plan"  #: the next control of the last trusted plan
    SAFE_STOP = "safe stop"  #: no plan left: ``v = v_min``, ``w = 0`` (clipped to the bounds)


@dataclass(frozen=True, slots=True)
class Fallback:
    """The applied fallback: its kind, and for the previous plan how many steps old that plan is."""

    kind: FallbackKind
    age: int = 0

    def __str__(self) -> str:
        return f"{self.kind}, step +{self.age}" if self.kind is FallbackKind.PREVIOUS_PLAN else str(self.kind)


@dataclass
class Decision:
    """What a controller decided at one step.

    ``failure`` is ``None`` when the solver's answer was trusted and applied (``ok``); otherwise it
    says why not, and ``fallback`` what was applied instead.  ``cut_by`` says that the step's solve
    was cut short (by the deadline or the step's budget): an ``ok`` step then applied the best plan
    it trusted by then, and the rest of the work carries over to the next step.  ``status`` is the
    solver's own status text, for the record (trajectory.csv); no code branches on it.
    """

    u: np.ndarray
    status: str = "ok"  #: the solver's status text (for the record only)
    failure: Failure | None = None  #: why the solver's answer was not used (None: it was)
    fallback: Fallback | None = None  #: what was applied instead, when ``failure`` is set
    cut_by: Cut | None = None  #: what cut the step's solve short, if anything
    iterations: int | None = None
    plan: np.ndarray | None = None  #: predicted world-frame states (T+1, 3), for plots and animation
    guide: np.ndarray | None = None  #: the world-frame states a guide proposed for this step, for plots
    extras: dict[str, Any] = field(default_factory=dict)

    @property
    def ok(self) -> bool:
        """Whether the solver's answer was trusted and applied."""
        return self.failure is None


class Controller(ABC):
    """Base class.  Subclasses set ``name`` and implement :meth:`solve`.

    Parameters
    ----------
    scenario
        The problem the controller is built for.
    **options
        The fields of the subclass's ``Options`` as keywords, converted and checked by
        :meth:`mpc.options.Options.build`.
    """

    name: ClassVar[str] = "controller"
    #: the options a user may pass (CLI ``--opt KEY=VALUE`` or keyword): a frozen dataclass
    Options: ClassVar[type[BaseOptions]] = BaseOptions
    #: this controller's options, built from ``Options`` and the keywords it was given
    options: BaseOptions
    #: True where :meth:`solve` stops its solver by :meth:`time_left_ms` (its answer is then never discarded)
    honours_deadline: bool = False
    #: the keys of ``Decision.extras`` the simulator records per step (trajectory.csv columns), in order
    recorded_extras: tuple[str, ...] = ()

    def __init__(self, scenario: Scenario, **options: Any):
        self.options = self.Options.build(self.name, options)
        self.scenario = scenario
        self.cost = TrackingCost.from_weights(scenario.cost)
        self.u_min = scenario.limits.u_min
        self.u_max = scenario.limits.u_max
        self._plan_u: np.ndarray | None = None  # last trusted control plan
        self._plan_age = 0
        self._deadline: Deadline | None = None  # this step's deadline, while it runs
        self._first_step: tuple[np.ndarray, Decision] | None = None  # from warm_up
        #: the moving discs as measured at the step being decided (:meth:`observe_agents`), None where none move
        self.agents: AgentSnapshot | None = None

    # ------------------------------------------------------------------ interface
    def reset(self) -> None:
        """Forget warm starts and plans (called by the simulator before a run)."""
        self._plan_u = None
        self._plan_age = 0
        self._first_step = None
        self.agents = None

    def observe_agents(self, snapshot: AgentSnapshot | None) -> None:
        """The moving discs as measured now (their positions and velocities, never a pedestrian's future), for the
        step about to be decided: the simulator tells every controller before :meth:`warm_up` and before each step.

        Parameters
        ----------
        snapshot : AgentSnapshot or None
            :meth:`mpc.agents.world.AgentWorld.snapshot`; None where nothing moves.
        """
        self.agents = snapshot

    def warm_up(self, x0: np.ndarray, max_step_ms: float | None = None) -> None:
        """Compute step 0's decision for the initial state ``x0`` now, without a deadline (after
        :meth:`reset`, before the loop and outside its timing); the first call at ``k = 0`` with this
        very ``x0`` returns it.  ``max_step_ms``: the deadline the run's steps will have (a controller
        may prepare for it)."""
        x0 = np.array(x0, dtype=float)
        self._first_step = None
        self._first_step = (x0, self(0, x0))

    @property
    def control_plan(self) -> np.ndarray | None:
        """The last trusted control plan ``(T, 2)`` (a copy; None before the first trusted solve or after
        :meth:`reset`): what the fallback applies from, stage by stage."""
        return None if self._plan_u is None else self._plan_u.copy()

    def _warm_step(self, k: int, x: np.ndarray) -> Decision | None:
        """The decision :meth:`warm_up` computed, if this is the step it was computed for (once)."""
        first, self._first_step = self._first_step, None
        if first is not None and k == 0 and np.array_equal(first[0], x):
            return first[1]
        return None

    def summarize_extras(self, extras: dict[str, list]) -> dict[str, Any]:
        """What a run's ``summary.json`` gains from the recorded step extras (``{key: per-step values}``)."""
        return {}

    def applied(self, k: int, x: np.ndarray, u: np.ndarray) -> np.ndarray | None:
        """A hook: step ``k``'s control was replaced by ``u`` after this controller proposed another (a safety
        shield, :mod:`mpc.controllers.shield`), from the measured state ``x``.  A controller that warm-starts from
        its last plan makes it the plan that starts with ``u``, and returns it as world states ``(T+1, 3)``; the
        default keeps nothing and returns None."""
        return None

    def _forget_warm_start(self) -> None:  # noqa: B027 - a hook: most controllers keep no warm start
        """After a solver raised: forget what the next step would warm-start from (where anything)."""

    def time_left_ms(self) -> float:
        """Milliseconds until this step's deadline (``inf`` without one)."""
        return time_left_ms(self._deadline)

    @abstractmethod
    def solve(self, k: int, x: np.ndarray) -> Decision:
        """Compute the control for state ``x`` at step ``k``."""

    def __call__(self, k: int, x: np.ndarray, max_step_ms: float | None = None) -> Decision:
        """:meth:`solve`, with exceptions, non-finite or out-of-bounds controls and (with
        ``max_step_ms``) overruns turned into fallbacks, unless the controller ``honours_deadline``."""
        x = np.asarray(x, dtype=float)
        warm = self._warm_step(k, x)
        if warm is not None:
            return warm
        saved = (self._plan_u, self._plan_age)
        t0 = now_ms()
        self._deadline = None if max_step_ms is None else Deadline(t0 + max_step_ms, float(max_step_ms))
        try:
            d = self.solve(k, x)
        except Exception as exc:  # noqa: BLE001 - a solver that raises must not end the run
            self._forget_warm_start()
            return self.fallback_decision(Failure.ERROR, f"{type(exc).__name__}: {exc}")
        finally:
            self._deadline = None
        elapsed_ms = now_ms() - t0
        if max_step_ms is not None and elapsed_ms > max_step_ms and not self.honours_deadline:
            # A real-time loop could not have used this answer: act as if it never came.
            self._plan_u, self._plan_age = saved
            return self.fallback_decision(Failure.OVERRUN, f"{elapsed_ms:.2f} ms > {max_step_ms:g} ms")
        u = np.asarray(d.u, dtype=float)
        if u.shape != (2,) or not np.all(np.isfinite(u)):
            return self.fallback_decision(Failure.REJECTED, f"non-finite control {u.tolist()}")
        if np.any(u < self.u_min - 1e-6) or np.any(u > self.u_max + 1e-6):
            return self.fallback_decision(Failure.REJECTED, f"control {u.round(4).tolist()} outside its bounds")
        d.u = np.clip(u, self.u_min, self.u_max)
        return d

    # ------------------------------------------------------------------ plans and fallbacks
    def remember_plan(self, U: np.ndarray) -> None:
        """Record a trusted control plan ``(T, 2)``; its first row is applied now."""
        self._plan_u = np.array(U, dtype=float)
        self._plan_age = 0

    def fallback(self) -> tuple[np.ndarray, Fallback]:
        """The next control of the last trusted plan, else stop (``v = v_min``, ``w = 0`` clipped)."""
        if self._plan_u is not None and self._plan_age + 1 < len(self._plan_u):
            self._plan_age += 1
            return self._plan_u[self._plan_age].copy(), Fallback(FallbackKind.PREVIOUS_PLAN, self._plan_age)
        safe = np.clip(np.zeros(2), self.u_min, self.u_max)
        return safe, Fallback(FallbackKind.SAFE_STOP)

    def fallback_decision(self, failure: Failure, status: str, **kw: Any) -> Decision:
        """The fallback's decision for a step whose answer was not used (``failure``: why; ``status``: the
        solver's text for the record)."""
        u, how = self.fallback()
        if failure in (Failure.DEADLINE, Failure.BUDGET):
            kw.setdefault("cut_by", Cut(failure.value))
        return Decision(u=u, status=status, failure=failure, fallback=how, **kw)
