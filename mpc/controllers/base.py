"""The one interface every controller implements, and the shared fallback rule.

A controller is built for a scenario (``Controller(scenario, **options)``),
then called once per step with the step index and the measured state.  It
returns a :class:`Decision`: the control to apply, whether its solver trusted
the answer, and, for MPCs, the predicted plan.  Solver failures are reported
in the decision, never raised: the controller applies :meth:`Controller.fallback`
(the next control of its last trusted plan, else the safest bounded control)
and says so.

**Start-up and deadlines.**  The simulator calls :meth:`Controller.warm_up` with the
initial state after :meth:`Controller.reset` and before step 0, outside the step timing:
step 0's decision is computed there (a cold, convergent solve) and returned by the first
call, so no control step pays for the start-up.  With ``max_step_ms = D`` a controller that
``honours_deadline`` is given the absolute deadline (:meth:`Controller.time_left`) and
returns within ``D`` plus :data:`DEADLINE_OVERHEAD_MS` the best plan it trusts by then; any
other controller's answer is discarded after an overrun (it falls back).
"""

from __future__ import annotations

import math
import time
from abc import ABC, abstractmethod
from dataclasses import dataclass, field
from typing import Any, ClassVar

import numpy as np

from ..cost import TrackingCost
from ..options import Options as BaseOptions
from ..scenario import Scenario

#: what a deadline-honouring step may take beyond ``max_step_ms``: the solver's last iteration and the
#: bookkeeping after it (measured in docs/design.md, "Bounded steps"); a smaller deadline is refused
DEADLINE_OVERHEAD_MS = 0.5


@dataclass
class Decision:
    """What a controller decided at one step."""

    u: np.ndarray
    status: str = "ok"  # the solver's own status word
    ok: bool = True  # False: the solver's answer was not trusted, ``u`` is a fallback
    fallback: str | None = None  # what was applied instead, when ``ok`` is False
    iterations: int | None = None
    plan: np.ndarray | None = None  # predicted world-frame states (T+1, 3), for plots and animation
    extras: dict[str, Any] = field(default_factory=dict)


class Controller(ABC):
    """Base class.  Subclasses set ``name`` and implement :meth:`solve`."""

    name: ClassVar[str] = "controller"
    #: the options a user may pass (CLI ``--opt KEY=VALUE`` or keyword): a frozen dataclass
    Options: ClassVar[type[BaseOptions]] = BaseOptions
    #: this controller's options, built from ``Options`` and the keywords it was given
    options: BaseOptions
    #: True where :meth:`solve` stops its solver by :meth:`time_left` (its answer is then never discarded)
    honours_deadline: bool = False

    def __init__(self, scenario: Scenario, **options: Any):
        self.options = self.Options.build(self.name, options)
        self.scenario = scenario
        self.cost = TrackingCost.from_weights(scenario.cost)
        self.u_min = scenario.limits.u_min
        self.u_max = scenario.limits.u_max
        self._plan_u: np.ndarray | None = None  # last trusted control plan
        self._plan_age = 0
        self._deadline: float | None = None  # perf_counter seconds by which this step must answer
        self._step_ms: float | None = None  # this step's max_step_ms (the deadline's length)
        self._first_step: tuple[np.ndarray, Decision] | None = None  # from warm_up

    # ------------------------------------------------------------------ interface
    def reset(self) -> None:
        """Forget warm starts and plans (called by the simulator before a run)."""
        self._plan_u = None
        self._plan_age = 0
        self._first_step = None

    def warm_up(self, x0: np.ndarray, max_step_ms: float | None = None) -> None:
        """Compute step 0's decision for the initial state ``x0`` now, without a deadline (after
        :meth:`reset`, before the loop and outside its timing); the first call at ``k = 0`` with this
        very ``x0`` returns it.  ``max_step_ms``: the deadline the run's steps will have (a controller
        may prepare for it)."""
        x0 = np.array(x0, dtype=float)
        self._first_step = None
        self._first_step = (x0, self(0, x0))

    def _warm_step(self, k: int, x: np.ndarray) -> Decision | None:
        """The decision :meth:`warm_up` computed, if this is the step it was computed for (once)."""
        first, self._first_step = self._first_step, None
        if first is not None and k == 0 and np.array_equal(first[0], x):
            return first[1]
        return None

    def _forget_warm_start(self) -> None:  # noqa: B027 - a hook: most controllers keep no warm start
        """After a solver raised: forget what the next step would warm-start from (where anything)."""

    def time_left(self) -> float:
        """Seconds until this step's deadline (``inf`` without one)."""
        return math.inf if self._deadline is None else self._deadline - time.perf_counter()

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
        t0 = time.perf_counter()
        self._deadline = None if max_step_ms is None else t0 + 1e-3 * max_step_ms
        self._step_ms = max_step_ms
        try:
            d = self.solve(k, x)
        except Exception as exc:  # noqa: BLE001 - a solver that raises must not end the run
            self._forget_warm_start()
            return self.fallback_decision(f"error: {type(exc).__name__}: {exc}")
        finally:
            self._deadline = self._step_ms = None
        elapsed_ms = 1e3 * (time.perf_counter() - t0)
        if max_step_ms is not None and elapsed_ms > max_step_ms and not self.honours_deadline:
            # A real-time loop could not have used this answer: act as if it never came.
            self._plan_u, self._plan_age = saved
            return self.fallback_decision(f"time limit: {elapsed_ms:.2f} ms > {max_step_ms:g} ms")
        u = np.asarray(d.u, dtype=float)
        if u.shape != (2,) or not np.all(np.isfinite(u)):
            return self.fallback_decision(f"non-finite control {u.tolist()}")
        if np.any(u < self.u_min - 1e-6) or np.any(u > self.u_max + 1e-6):
            return self.fallback_decision(f"control {u.round(4).tolist()} outside its bounds")
        d.u = np.clip(u, self.u_min, self.u_max)
        return d

    # ------------------------------------------------------------------ plans and fallbacks
    def remember_plan(self, U: np.ndarray) -> None:
        """Record a trusted control plan ``(T, 2)``; its first row is applied now."""
        self._plan_u = np.array(U, dtype=float)
        self._plan_age = 0

    def fallback(self) -> tuple[np.ndarray, str]:
        """The next control of the last trusted plan, else stop (``v = v_min``, ``w = 0`` clipped)."""
        if self._plan_u is not None and self._plan_age + 1 < len(self._plan_u):
            self._plan_age += 1
            return self._plan_u[self._plan_age].copy(), f"previous plan, step +{self._plan_age}"
        safe = np.clip(np.zeros(2), self.u_min, self.u_max)
        return safe, "safe stop"

    def fallback_decision(self, status: str, **kw: Any) -> Decision:
        u, how = self.fallback()
        return Decision(u=u, status=status, ok=False, fallback=how, **kw)
