"""Deadlines and step budgets: what one control step may spend, in one unit, milliseconds.

A run with ``max_step_ms = D`` gives every control step a :class:`Deadline` ``D`` ms after the step
starts (:meth:`Controller.__call__ <mpc.controllers.base.Controller.__call__>` sets it;
:meth:`~mpc.controllers.base.Controller.time_left_ms` reads it).  A controller that
``honours_deadline`` stops its solver by then and answers within ``D + DEADLINE_OVERHEAD_MS``
with the best plan it trusts; any other controller's late answer is discarded (a fallback).

The convex CEC also has a per-step :class:`StepBudget`: at most ``step_qps`` QPs and ``step_iters``
solver iterations in all, and the deadline's time.  What a budget or deadline leaves undone is
recorded as the step's :class:`Cut` (``deadline`` or ``budget``) and carries over to the next step.

Every time here is in milliseconds on the ``time.perf_counter`` clock; a solver that wants
seconds (OSQP's ``time_limit``) is given ``1e-3`` times the figure at its own call, nowhere else.
The constants were measured (docs/design.md, "Bounded steps and deadlines"): each is what a part of a step takes
on the development machine, with room to spare.
"""

from __future__ import annotations

import enum
import math
import time
from dataclasses import dataclass

#: what a deadline-honouring step may take beyond ``max_step_ms``: the solver's last iteration and the
#: bookkeeping after it; a smaller deadline is refused
DEADLINE_OVERHEAD_MS = 0.5

# ---- the convex CEC (OSQP)
#: a qpsolvers backend that takes a time limit (HiGHS, Clarabel, SCS, OSQP) stops a solve after this long,
#: deadline or not: HiGHS 1.16's QP solver can loop without end on a convex QP of the layout that the other
#: backends solve in a millisecond (tests/test_qp.py keeps one); a stopped solve is a failed one, and the
#: step falls back
BACKEND_SOLVE_CAP_MS = 1000.0
#: the time a QP needs beyond OSQP's own (linearise before, checks after)
QP_OVERHEAD_MS = 0.06
#: the least time worth starting a QP with
QP_MIN_MS = 0.1

# ---- the exact CEC (IPOPT, fatrop)
#: a solve starts only while this much of the step has not gone (the guess before it, the unpacking after:
#: ~0.3 ms, and a solve's start-up and last iteration, up to ~0.7 ms, less DEADLINE_OVERHEAD_MS); fatrop's
#: iteration cap is the time the deadline leaves after this
NLP_STEP_RESERVE_MS = 0.8
#: fatrop has no time limit: its iteration cap is the time it is given over this factor times the measured
#: CPU time of one iteration (the least over the uncapped solves so far: the warm-up's, at least)
FATROP_ITERATION_MARGIN = 1.5
#: IPOPT's deadline watch: the next iteration is expected to take this factor times the last one ...
ITERATION_MARGIN = 1.5
#: ... and the step to need this after IPOPT stops (IPOPT's wrap-up, ~0.25 ms, and the step's own); an
#: iteration starts only if both fit before the deadline plus DEADLINE_OVERHEAD_MS (chosen on seeds 1000-1019 of
#: the default scenario at a 3 ms deadline)
AFTER_SOLVE_MS = 0.4
#: IPOPT: a solve (the incumbent's or a candidate plan's) starts only if this many iterations, at the least
#: measured rate, and NLP_STEP_RESERVE_MS fit in what is left of the step; the watch stops it in time
WATCHED_MIN_ITERATIONS = 3
#: IPOPT: a candidate plan's solve leaves this much more than AFTER_SOLVE_MS for the choice among the classes'
#: plans (their rollouts: 0.4 ms for two classes among a suite layout's discs)
CHOICE_MS = 0.5


def now_ms() -> float:
    """The clock every deadline is on: ``time.perf_counter`` in milliseconds."""
    return 1e3 * time.perf_counter()


class Cut(enum.StrEnum):
    """What cut a step's solve short (the rest of its work carries over to the next step)."""

    DEADLINE = "deadline"  #: the step's deadline (``max_step_ms``)
    BUDGET = "budget"  #: the step's QP or iteration budget (``step_qps``, ``step_iters``)


@dataclass(frozen=True, slots=True)
class Deadline:
    """The time by which one control step must answer."""

    at_ms: float  #: the deadline on the :func:`now_ms` clock
    length_ms: float  #: the step's ``max_step_ms`` (how long the step was given)

    @classmethod
    def after(cls, length_ms: float) -> Deadline:
        """A deadline ``length_ms`` from now."""
        return cls(now_ms() + length_ms, float(length_ms))

    def left_ms(self) -> float:
        """Milliseconds until the deadline (negative once it has passed)."""
        return self.at_ms - now_ms()


def time_left_ms(deadline: Deadline | None) -> float:
    """Milliseconds until ``deadline`` (``inf`` without one)."""
    return math.inf if deadline is None else deadline.left_ms()


@dataclass(slots=True)
class StepBudget:
    """What one control step may still spend: QPs, solver iterations, and (with a deadline) time.

    ``cut`` records what left something undone (the first of the deadline or the budget to do so).
    """

    qps: float
    iterations: float
    deadline: Deadline | None = None
    cut: Cut | None = None
    _part: StepBudget | None = None
    _part_qps: float = 0.0

    @classmethod
    def unbounded(cls) -> StepBudget:
        return cls(math.inf, math.inf)

    @property
    def bounded(self) -> bool:
        """Whether anything (the deadline or an iteration budget) can cut a solve short."""
        return self.deadline is not None or not math.isinf(self.iterations)

    def mark(self, cut: Cut | None) -> None:
        """Record ``cut`` unless something cut the step already."""
        if self.cut is None:
            self.cut = cut

    def allows_qp(self) -> bool:
        """Whether one more QP may start (else ``cut`` records why not)."""
        if self.qps < 1 or self.iterations < 1:
            self.mark(Cut.BUDGET)
            return False
        if self.deadline is not None and self.deadline.left_ms() < QP_MIN_MS + QP_OVERHEAD_MS:
            self.mark(Cut.DEADLINE)
            return False
        return True

    def limits(self) -> tuple[int | None, float | None]:
        """The next QP's iteration cap and time limit (ms); None: the solver's own."""
        cap = None if math.isinf(self.iterations) else int(self.iterations)
        if self.deadline is None:
            return cap, None
        return cap, self.deadline.left_ms() - QP_OVERHEAD_MS

    def spend(self, iterations: int) -> None:
        self.qps -= 1
        self.iterations -= max(iterations, 0)

    def half(self) -> StepBudget:
        """A part of this budget with half its QPs (rounded up), to be :meth:`absorb`-ed back."""
        part = StepBudget(self.qps if math.isinf(self.qps) else math.ceil(self.qps / 2), self.iterations, self.deadline)
        self._part, self._part_qps = part, part.qps
        return part

    def absorb(self) -> None:
        """Spend what the part from :meth:`half` spent."""
        part = self._part
        assert part is not None, "absorb() follows half()"
        if not math.isinf(self.qps):
            self.qps -= self._part_qps - part.qps
        self.iterations = part.iterations
        self.mark(part.cut)
