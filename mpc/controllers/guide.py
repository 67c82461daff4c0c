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

What a guide did is recorded per step (:data:`GUIDE_EXTRAS`): the guide plan's cost under the MPC's own
cost (``guide_cost``, its terminal term included) and whether the applied plan passes some disc on the
other side than the guide's plan (``left_guide``: a disc centre lies between the two, :func:`guide_extras`).
A guide is found by name among the plugins' ``guide`` providers (:mod:`mpc.plugins`); where it cannot
serve a scenario (no policy can be built for it) the controller is not built: one
:class:`~mpc.errors.OptionError`, never a silent unguided run.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, ClassVar, NamedTuple, Protocol

import numpy as np

from ..cost import TrackingCost
from ..errors import OptionError
from ..geometry import discs_between, wrap_angle
from ..options import option
from ..plugins import check_provider, provider
from ..scenario import Scenario
from .terminal import PolicySourceOptions, policy_file

#: the step extras a guided MPC records: the guide plan's cost and whether the applied plan left its class
GUIDE_EXTRAS = ("guide_cost", "left_guide")


class GuidePlan(NamedTuple):
    """A guide's proposal: world states ``X`` ``(T+1, 3)`` from the measured state, controls ``U`` ``(T, 2)``."""

    X: np.ndarray
    U: np.ndarray


class Guide(Protocol):
    """What an MPC asks a guide (a ``guide`` provider's factory returns one)."""

    def plan(self, k: int, x: np.ndarray, T: int) -> GuidePlan:
        """The plan from state ``x`` at step ``k`` over ``T`` steps."""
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

    @property
    def guided(self) -> bool:
        return not (isinstance(self.guide, str) and self.guide == "none")

    def validate(self) -> None:
        super().validate()
        if isinstance(self.guide, str):
            check_provider("guide", self.guide, "guide")
        elif not callable(getattr(self.guide, "plan", None)):
            raise OptionError(f"guide: must be a guide's name or an object with plan(k, x, T), got {self.guide!r}")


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
) -> dict[str, Any]:
    """A guided step's :data:`GUIDE_EXTRAS`: the guide plan's cost (errors ``E``, controls ``U``; ``terminal``: the
    MPC's terminal cost where it is not ``l_T``) and whether a disc centre lies between the guide's states
    ``guide_X`` and the applied plan's ``plan_X`` (:func:`mpc.geometry.discs_between`: they left its class)."""
    left = bool(len(centers)) and bool(discs_between(guide_X[:, :2], plan_X[:, :2], centers).any())
    return {"guide_cost": float(cost.plan_cost(E, U, terminal)), "left_guide": left}
