r"""Guides: a plan from elsewhere for an MPC to linearise around ("the DP proposes, the MPC refines").

A local MPC starts every step from its own previous plan, shifted; once that plan sits on the wrong side
of a disc, or has stopped before one, the linearisation cannot see the way out.  With a *guide* the step's
nominal comes from a :class:`Guide` instead: the plan it proposes from the measured state,

    (X^, U^) = guide.plan(k, x_k, T),      X^ = (x^_0 = x_k, ..., x^_T),   U^ = (u^_0, ..., u^_{T-1})

and the MPC solves its usual problem around it: the QP's linearisation point (dynamics, Gauss-Newton
cost, tangent half-spaces, the chance constraints' margins), the NLP's initial guess.  The
multipliers are still the last solve's, shifted by one step (a guide proposes a plan, not duals).  With
``guide = "gpi"`` the plan is the scenario's GPI policy rolled out through the mean dynamics
(:mod:`dp.rollout`, from the same cached policy as ``--solver gpi``): the DP's plan already passes each
disc on the side its value prefers, and the MPC refines it against the exact cost and constraints.

The plan in the MPC's error coordinates (:func:`guide_errors`) is ``e^_t = x^_t - r_t`` with the heading
difference wrapped and then made continuous along the plan from the measured ``e_0`` (the window's
heading is unwrapped), so ``E^[0] = e_0`` exactly.

The first step, and the first after a failure, start from the guide's plan too (the MPC's cold start
converged from it, without the obstacle-free first phase that lets the cost pick the side of each disc
where the guess is the reference's own rollout): the side is the guide's.

**The check** (:class:`GuideCheck`, ``guide_check = true``).  Each step, the refined plan's controls
``U_r`` and the guide's ``U^`` are judged by one yardstick, their cost under the MPC's model rolled out
from the measured state through the dynamics,

    J_h(U) = sum_{t<h} gamma^t l(e_t, u_t) + gamma^h C_h(e_h) + rho * (margin violations of stages 1..h)
             + COLLISION_COST * (depth into the discs and out of the box)

over the steps ``h`` before the reference window stops (``r_{h+1} = r_h``; ``h = T`` where it moves
throughout, at least 1), with ``C_T`` the MPC's own terminal cost (``l_T``, or ``V`` with ``terminal=gpi``)
and, where the reference stops within the window (``h < T``), ``C_h = V_guide(k + h, .)``: the guide's own
cost-to-go from the stop (GPI's value; a guide without one, ``l_T``).  Past a stop the MPC's noise-free
plan is no model of the cost (a robot that cannot reverse pays for every overshoot the noise brings), and
the guide's value, solved with the noise, is.  The guide's control ``u^_0`` is applied where
``J_h(U^) <= J_h(U_r)`` (the refinement did not improve on it), else the refined ``u_0``; the step records
which (``applied``, an :class:`Applied`) and both costs (``check_refined``, ``check_guide``).

What a guide did is recorded per step (:data:`GUIDE_EXTRAS`): the guide plan's cost under the MPC's own
cost (``guide_cost``, its terminal term included), whether the applied plan passes some disc on the
other side than the guide's plan (``left_guide``: a disc centre lies between the two, :func:`guide_extras`),
and the check's verdict.
A guide is found by name among the plugins' ``guide`` providers (:mod:`mpc.plugins`); where it cannot
serve a scenario (no policy can be built for it) the controller is not built: one
:class:`~mpc.errors.OptionError`, never a silent unguided run.
"""

from __future__ import annotations

import enum
import functools
import importlib
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, ClassVar, NamedTuple, Protocol

import numpy as np

from ..cost import TrackingCost
from ..dynamics import unicycle_rollout
from ..errors import OptionError
from ..geometry import discs_between, wrap_angle
from ..options import option
from ..plugins import check_provider, provider
from ..scenario import Scenario
from .candidates import COLLISION_COST
from .terminal import PolicySourceOptions, policy_file

#: the step extras a guided MPC records: the guide plan's cost, whether the applied plan left its class, and the
#: check's verdict (which plan's control was applied) with the two plans' costs by its yardstick
GUIDE_EXTRAS = ("guide_cost", "left_guide", "applied", "check_refined", "check_guide")
#: the check's weight per metre a rollout goes into the safety margins (the convex CEC's ``slack_penalty``)
CHECK_PENALTY = 1e4


class Applied(enum.StrEnum):
    """Whose control a guided step applied (:class:`GuideCheck`)."""

    REFINED = "refined"  #: the MPC's refined plan: it costs less than the guide's by the check's yardstick
    GUIDE = "guide"  #: the guide's plan: the refinement did not improve on it


class GuidePlan(NamedTuple):
    """A guide's proposal: world states ``X`` ``(T+1, 3)`` from the measured state, controls ``U`` ``(T, 2)``."""

    X: np.ndarray
    U: np.ndarray


class Guide(Protocol):
    """What an MPC asks a guide (a ``guide`` provider's factory returns one).

    A guide may also have ``value(k, E) -> (n,)``: its cost-to-go from errors ``E`` ``(n, 3)`` at step ``k``
    (GPI's ``V_k``), which :class:`GuideCheck` uses where the reference stops."""

    def plan(self, k: int, x: np.ndarray, T: int) -> GuidePlan | None:
        """The plan from state ``x`` at step ``k`` over ``T`` steps (None: no plan here, the MPC's own step)."""
        ...


@dataclass(frozen=True)
class GuideOptions(PolicySourceOptions):
    """The guide's option, a group of every MPC's options."""

    GROUP: ClassVar[str] = "guide"

    guide: Any = option(
        "none",
        "where each step's nominal comes from: 'none' (the MPC's own plan, shifted) or a guide provider: 'gpi' "
        "(the scenario's GPI policy rolled out T steps from the measured state); from Python, a ready Guide",
    )
    guide_check: bool = option(
        True,
        "with a guide: apply the guide's control wherever the refined plan does not cost less than the guide's, "
        "both rolled out under the MPC's cost (GPI's value from where the reference stops)",
    )

    @property
    def guided(self) -> bool:
        return not (isinstance(self.guide, str) and self.guide == "none")

    def validate(self) -> None:
        super().validate()
        if isinstance(self.guide, str):
            check_provider("guide", self.guide, "guide")
        elif not callable(getattr(self.guide, "plan", None)):
            raise OptionError(f"guide: must be a guide's name or an object with plan(k, x, T), got {self.guide!r}")
        self.inert("guide_check", self.guided, "without a guide", "set a guide")


def resolve_guide(owner: str, scenario: Scenario, guide: Any, source: Any = None) -> Guide | None:
    """A controller's ``guide`` option read: ``None`` without one, a ready :class:`Guide` as it is, else the
    named provider's guide for ``scenario`` (``source``: the ``policy`` option, a GPI policy file or None)."""
    if isinstance(guide, str) and guide == "none":
        return None
    if not isinstance(guide, str):
        ready: Guide = guide
        return ready
    factory = provider("guide", guide, owner)
    made: Guide = factory(scenario, owner, policy=policy_file(source))
    return made


def guide_errors(plan: GuidePlan, window: np.ndarray, e0: np.ndarray) -> np.ndarray:
    """The plan's states as errors ``(T+1, 3)`` against the reference ``window`` (heading unwrapped), starting at
    exactly ``e0``: position differences, and heading differences wrapped, then continuous from ``e0``."""
    E = np.asarray(plan.X, dtype=float) - window
    E[:, 2] = wrap_angle(E[:, 2])
    E[0] = e0
    E[1:, 2] = e0[2] + np.cumsum(wrap_angle(np.diff(E[:, 2])))
    return E


def guide_extras(
    cost: TrackingCost,
    E: np.ndarray,
    U: np.ndarray,
    guide_X: np.ndarray,
    plan_X: np.ndarray,
    centers: np.ndarray,
    terminal: Callable[[np.ndarray], Any] | None = None,
    verdict: GuideVerdict | None = None,
) -> dict[str, Any]:
    """A guided step's :data:`GUIDE_EXTRAS`: the guide plan's cost (errors ``E``, controls ``U``; ``terminal``: the
    MPC's terminal cost where it is not ``l_T``), whether a disc centre lies between the guide's states
    ``guide_X`` and the applied plan's ``plan_X`` (:func:`mpc.geometry.discs_between`: they left its class) and
    the check's ``verdict`` (which has the guide plan's cost already), where it was made."""
    left = bool(len(centers)) and bool(discs_between(guide_X[:, :2], plan_X[:, :2], centers).any())
    if verdict is None:
        return {"guide_cost": float(cost.plan_cost(E, U, terminal)), "left_guide": left}
    return {"guide_cost": verdict.guide_cost, "left_guide": left, **verdict.extras()}


@dataclass(frozen=True, slots=True)
class GuideVerdict:
    """What :class:`GuideCheck` decided at a step: whose control to apply, the two plans' costs by its
    yardstick over ``horizon`` steps, and the guide plan's cost under the MPC's own cost (``guide_cost``,
    :data:`GUIDE_EXTRAS`)."""

    applied: Applied
    refined: float
    guide: float
    horizon: int
    guide_cost: float

    def extras(self) -> dict[str, Any]:
        return {"applied": self.applied, "check_refined": self.refined, "check_guide": self.guide}


def moving_steps(window: np.ndarray) -> int:
    """How many steps the reference window ``(T+1, 3)`` moves before it first stops (``r_{t+1} = r_t``):
    ``T`` where it moves throughout."""
    xy = window[:, :2]
    still = (xy[1:] == xy[:-1]).all(axis=1)
    return int(still.argmax()) if still.any() else len(window) - 1


class GuideCheck:
    """The guided MPCs' guarantee (the module docstring's yardstick), shared by the QP and the NLP.

    The refined plan is rolled out from the measured state through the dynamics; the guide's plan is its
    states ``X`` (the guide's own rollout of its controls from the same state).  The margin violations are
    those of the candidate plans' choice (:meth:`mpc.controllers.candidates.CandidatePlanner.rollout_costs`):
    the safety margins' discs and box at ``CHECK_PENALTY`` per metre, the discs and the box themselves at
    :data:`~mpc.controllers.candidates.COLLISION_COST`.

    A step's work is one batch of two plans in preallocated arrays: one rollout (the refined plan's), one call
    each of the cost's stage and terminal terms, and the margins' penalties only where a state enters a margin
    (:func:`enters_margins`, compiled, decides; numpy computes them as the yardstick sums them).

    Parameters
    ----------
    scenario
        The problem (time step, discs, box, margin).
    cost
        The MPC's tracking cost.
    guide
        The controller's guide; its ``value(k, E)``, where it has one, is the cost-to-go from a stop.
    """

    def __init__(self, scenario: Scenario, cost: TrackingCost, guide: Guide):
        self.value: Callable[[int, np.ndarray], Any] | None = getattr(guide, "value", None)
        self.cost, self.dt, self.margin = cost, scenario.dt, scenario.safety_margin
        m = scenario.safety_margin
        xmin, xmax, ymin, ymax = scenario.limits.workspace
        # the box less its margin as a centre and half-widths: a point is max(|p - c| - half) outside it
        self.box_center = np.array([(xmin + xmax) / 2, (ymin + ymax) / 2])
        self.box_half = np.array([(xmax - xmin) / 2 - m, (ymax - ymin) / 2 - m])
        self.centers = np.ascontiguousarray(scenario.obstacle_centers)
        self.radii = scenario.obstacle_radii + m
        self.radii2 = self.radii**2
        T = scenario.cost.horizon
        self.discount = cost.gamma ** np.arange(T + 1)
        # the step's work arrays, both plans as one batch of two (refined, guide): states, controls, errors
        self._X = np.empty((2, T + 1, 3))
        self._U = np.empty((2, T, 2))
        self._E = np.empty((2, T + 1, 3))
        self._stage_discount = self.discount[:T].copy()
        self._final_discount = float(self.discount[T])
        self._gate = compiled(enters_margins)  # compiled (or loaded from numba's cache) here, not in a step:
        self._gate(self._X, 0, self.box_center, self.box_half, self.centers, self.radii2)
        self._moving: dict[int, int] = {}  # moving_steps of step k's window (a window is the step's)

    def __call__(
        self,
        k: int,
        x: np.ndarray,
        window: np.ndarray,
        U: np.ndarray,
        plan: GuidePlan,
        terminal: Callable[[np.ndarray], Any] | None = None,
        extra: Callable[[np.ndarray], np.ndarray] | None = None,
    ) -> GuideVerdict:
        """The verdict at one step.

        Parameters
        ----------
        k, x
            The step and the measured state.
        window
            The reference window ``(T+1, 3)`` (heading unwrapped).
        U
            The refined plan's controls ``(T, 2)``, within their bounds.
        plan
            The guide's plan for this step.
        terminal
            The MPC's terminal cost where it is not ``l_T`` (``terminal=gpi``).
        extra
            A cost both plans are charged besides, of their states ``(2, T+1, 3)`` (refined, guide) to ``(2,)``:
            the moving agents' (:meth:`mpc.controllers.agents.AgentStages.plan_cost`), so that the check never
            prefers a plan that walks into a predicted pedestrian.

        Returns
        -------
        GuideVerdict
            Whose control to apply, the two plans' costs by the yardstick, over how many steps, and the guide
            plan's cost under the MPC's own cost.
        """
        T = len(U)
        X, both, E = self._X, self._U, self._E
        X[0] = unicycle_rollout(x, U, self.dt)
        X[1] = plan.X
        both[0] = U
        both[1] = plan.U
        np.subtract(X, window, out=E)  # headings unwrapped: the cost is periodic in them, V wraps them
        stage = self.cost.stage(E[:, :T], both)
        stage *= self._stage_discount
        lT = self.cost.terminal(E[:, T]) if terminal is None else terminal(E[:, T])
        total = np.add.reduce(stage, axis=1) + self._final_discount * lT  # the MPC's own cost of each plan
        h = self._moving.get(k)
        if h is None:
            h = self._moving[k] = max(moving_steps(window), 1)
        if h < T:  # from the stop on, the guide's cost-to-go (without one, l_T)
            eh = E[:, h]
            tail = self.cost.terminal(eh) if self.value is None else self.value(k + h, eh)
            judged = np.add.reduce(stage[:, :h], axis=1) + self.discount[h] * tail
        else:
            judged = total
        if self._gate(X, h, self.box_center, self.box_half, self.centers, self.radii2):
            judged = self._with_margins(judged, X[:, 1 : h + 1, :2])
        if extra is not None:
            judged = judged + extra(X)
        refined, guide = judged.tolist()
        applied = Applied.GUIDE if guide <= refined else Applied.REFINED
        return GuideVerdict(applied, refined, guide, h, total.item(1))

    def _with_margins(self, judged: np.ndarray, p: np.ndarray) -> np.ndarray:
        """``judged`` plus each plan's margin penalty and collision cost over its points ``p`` ``(2, h, 2)``."""
        into = (np.abs(p - self.box_center) - self.box_half).max(axis=2)  # > 0: into the box's margin
        if len(self.centers):
            rel = p[:, :, None, :] - self.centers
            discs = self.radii - np.sqrt((rel * rel).sum(axis=3))
            into = np.concatenate([into, discs.reshape(2, -1)], axis=1)
        judged = judged + CHECK_PENALTY * np.maximum(into, 0.0).sum(axis=1)
        return judged + COLLISION_COST * np.maximum(into - self.margin, 0.0).sum(axis=1)


def enters_margins(
    X: np.ndarray, h: int, box_center: np.ndarray, box_half: np.ndarray, centers: np.ndarray, radii2: np.ndarray
) -> bool:
    """Whether a state ``X[j, t]`` of the plans ``X`` ``(n, T+1, 3)``, ``t = 1..h``, lies in a safety margin:
    beyond the box's (``|p - c| > half`` on an axis, which is ``|p - c| - half > 0`` exactly) or within a disc's
    (the squared distance ``dx dx + dy dy``, summed as numpy sums it, below the radius squared ``radii2``).

    :class:`GuideCheck`'s gate: only where it holds are the margins' penalties computed (in numpy, as the
    yardstick sums them).  A loop with an early exit, compiled by :func:`compiled`; its arithmetic is the
    numpy test's, operation for operation, so the gate is the same (tests/test_guide.py checks it).
    """
    for j in range(X.shape[0]):
        for t in range(1, h + 1):
            px = X[j, t, 0]
            py = X[j, t, 1]
            if abs(px - box_center[0]) > box_half[0] or abs(py - box_center[1]) > box_half[1]:
                return True
            for i in range(centers.shape[0]):
                dx = px - centers[i, 0]
                dy = py - centers[i, 1]
                if dx * dx + dy * dy < radii2[i]:
                    return True
    return False


@functools.cache
def compiled(fn: Callable[..., Any]) -> Callable[..., Any]:
    """``fn`` compiled by numba (``njit``, cached on disk where numba can write a cache, else compiled once per
    process), or ``fn`` itself where numba is not installed.  Built on first use: the guided MPCs import numba
    with their guide's rollout anyway, a plain MPC never does."""
    try:
        numba = importlib.import_module("numba")
    except ImportError:  # pragma: no cover - numba is a dependency; without it the loop runs as Python
        return fn
    try:
        return numba.njit(cache=True)(fn)
    except RuntimeError:  # "no locator available": no writable cache directory
        return numba.njit(cache=False)(fn)
