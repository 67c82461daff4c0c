r"""A safety shield for every controller: a least-restrictive filter on the applied control by a failure probability.

The risk model
--------------
A *failure* is a step whose noisy next position leaves the free space (enters a disc at its true radius
or leaves the workspace: ``Scenario.clearance < 0``, what the metrics count as a collision).  A shield
provider (:mod:`mpc.plugins`, kind ``"shield"``; the ``dp`` plugin's ``"dp"``, :mod:`dp.safety`) gives a
:class:`RiskModel` of the scenario: at step ``k`` and a continuous state ``x``, for any control ``u``,

    Q_F(x, u) = p_hit(x, u) + (1 - p_hit(x, u)) * gamma * F(next state)           (RiskModel.q)

the least probability, over every policy that starts with ``u``, of a failure within the shield's
look-ahead (``shield_horizon`` = H steps, discount ``gamma = 1 - 1/H``: see :mod:`dp.safety`), and

    F*(x) = min_{u in U_f} Q_F(x, u)                                             (the step's ``risk``)

over the provider's fine control set ``U_f`` (:attr:`RiskModel.controls`), with ``u_s`` its minimiser,
the *safest* control.

The filter
----------
At each step the wrapped controller proposes ``u_p``; the shield applies

    u = u_p                                   if Q_F(x, u_p) <= tau,    tau = max(eps, F*(x) + slack)
    u = argmin_{u in A} (u - u_p)' R (u - u_p)   otherwise, A = {u in C : Q_F(x, u) <= tau}

with ``eps = shield_eps`` (a risk budget: below it any control passes), ``slack = shield_slack`` (the
excess over the least achievable risk that passes, so that the risk the noise makes unavoidable does
not force interventions), ``R`` the tracking cost's control weight (:class:`mpc.cost.TrackingCost`) and
the candidates ``C`` the fine set and :data:`SEGMENT_POINTS` points of the segment from ``u_p`` to ``u_s``
(``u_s`` itself among them, so ``A`` is never empty: ``Q_F(x, u_s) = F* <= tau``).  The filter is
*least restrictive*: it changes nothing while the proposal's risk is within ``tau``, and otherwise the
least it can (in ``R``'s norm) among the candidates.  ``shield_eps = 1`` lets every control through
(``Q_F <= 1``): the run is the unshielded one, bit for bit.

Feeding back
------------
After a replacement the shield calls the controller's :meth:`~mpc.controllers.base.Controller.applied`
hook: an MPC's stored plan becomes the plan whose first control is the applied one (its errors rolled
through the dynamics from the measured state, multipliers kept), so its next warm start goes on from what
the robot did, not from what it proposed.  Every step records ``risk`` (``F*``), ``risk_proposed``
(``Q_F(x, u_p)``) and ``shielded`` (trajectory.csv); summary.json counts the interventions
(``shield_interventions``).  The shield's work is part of the step's time.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, ClassVar, Protocol

import numpy as np

from ..options import Options, option
from ..plugins import check_provider, provider
from ..scenario import Scenario
from .base import Controller, Decision
from .terminal import policy_file

#: the defaults, chosen on the tuning cases (docs/design.md, "Safety shield")
DEFAULT_EPS = 0.001
DEFAULT_SLACK = 0.001
DEFAULT_HORIZON = 20
#: the most look-ahead steps (the failure probability's solve slows as gamma^P nears 1)
MAX_HORIZON = 200
#: candidate points on the segment from the proposal to the safest control (the last is the safest)
SEGMENT_POINTS = 32
#: the step extras a shielded controller records, after its own
SHIELD_EXTRAS = ("risk", "risk_proposed", "shielded")


@dataclass(frozen=True)
class ShieldOptions(Options):
    """The safety shield's options, a group of every registered controller's options."""

    GROUP: ClassVar[str] = "safety shield"

    shield: str = option(
        "none",
        "a safety filter on the applied control: 'none', or a shield provider: 'dp' (the GPI grid's failure "
        "probability; the scenario's policy is solved and cached as for --solver gpi)",
    )
    shield_eps: float = option(
        DEFAULT_EPS,
        "risk budget in (0, 1]: a control whose failure probability is at most this passes (1: never intervene)",
        minimum=0.0,
        maximum=1.0,
        exclusive="minimum",
    )
    shield_slack: float = option(
        DEFAULT_SLACK,
        "a control whose failure probability is within this of the least achievable passes",
        minimum=0.0,
        maximum=1.0,
    )
    shield_horizon: int = option(
        DEFAULT_HORIZON, "the shield's look-ahead H in steps (discount 1 - 1/H)", minimum=1, maximum=MAX_HORIZON
    )
    shield_policy: str | None = option(
        None,
        "the GPI policy file the shield's provider uses; None: the controller's own 'policy' option where it has "
        "one, else the cache (as --solver gpi)",
    )

    @property
    def shielded(self) -> bool:
        return self.shield != "none"

    def validate(self) -> None:
        super().validate()
        check_provider("shield", self.shield, "shield")
        self.inert(
            ("shield_eps", "shield_slack", "shield_horizon", "shield_policy"),
            self.shielded,
            "without a shield",
            "set shield=dp",
        )


class RiskModel(Protocol):
    """What a shield asks of its provider (module docstring): ``Q_F`` at a continuous state."""

    #: the fine control set ``U_f`` ``(n, 2)``: ``F*(x) = min`` of :meth:`q` over it
    controls: np.ndarray
    #: the look-ahead ``H`` it was solved for
    horizon: int

    def q(self, k: int, x: np.ndarray, U: np.ndarray) -> np.ndarray:
        """``Q_F(x, u)`` at step ``k`` for each row of ``U`` ``(m, 2)``: ``(m,)`` probabilities in ``[0, 1]``."""
        ...


@dataclass(frozen=True, slots=True)
class ShieldChoice:
    """One step's verdict: the control to apply, whether it replaced the proposal, ``F*(x)``, ``Q_F(x, u_p)``
    and ``Q_F(x, u)``."""

    u: np.ndarray
    shielded: bool
    risk: float
    risk_proposed: float
    risk_applied: float


class Shield:
    """The filter of the module docstring on a :class:`RiskModel`.

    Parameters
    ----------
    model : RiskModel
        ``Q_F`` and the fine control set.
    eps, slack : float
        The budget and the slack of the rule ``Q_F(x, u_p) <= max(eps, F*(x) + slack)``.
    R : array_like
        ``(2, 2)`` the weight of the distance to the proposal.
    """

    def __init__(self, model: RiskModel, eps: float, slack: float, R: Any):
        self.model = model
        self.eps, self.slack = float(eps), float(slack)
        self.R = np.asarray(R, dtype=float)
        fine = np.asarray(model.controls, dtype=float)
        self._stack = np.vstack([np.zeros((1, 2)), fine])  # row 0: the proposal, then U_f
        self._s = np.arange(1, SEGMENT_POINTS + 1)[:, None] / SEGMENT_POINTS  # (0, 1]: the last is u_s

    def decide(self, k: int, x: np.ndarray, u_p: np.ndarray) -> ShieldChoice:
        """The control to apply at step ``k`` and state ``x`` for the proposal ``u_p``.

        Parameters
        ----------
        k : int
            The step.
        x : ndarray
            ``(3,)`` the measured state.
        u_p : ndarray
            ``(2,)`` the proposed control.

        Returns
        -------
        ShieldChoice
            ``u`` is ``u_p`` itself (the same object) when it passes.
        """
        U = self._stack
        U[0] = u_p
        q = self.model.q(k, x, U)
        q_p, q_f = float(q[0]), q[1:]
        i = int(np.argmin(q_f))
        least = float(q_f[i])
        tau = max(self.eps, least + self.slack)
        if q_p <= tau:
            return ShieldChoice(u_p, False, least, q_p, q_p)
        u_s = U[1 + i]
        segment = u_p + self._s * (u_s - u_p)
        q_seg = self.model.q(k, x, segment)
        candidates = np.vstack([U[1:][q_f <= tau], segment[q_seg <= tau]])
        risks = np.concatenate([q_f[q_f <= tau], q_seg[q_seg <= tau]])
        d = candidates - u_p
        j = int(np.argmin(np.einsum("ij,jk,ik->i", d, self.R, d)))
        return ShieldChoice(candidates[j].copy(), True, least, q_p, float(risks[j]))


class ShieldedController(Controller):
    """A controller whose every control passes a :class:`Shield` (module docstring).

    It delegates everything to the inner controller (name, options, reset, warm-up, the step with its
    deadline and fallbacks, the recorded extras and their summary) and filters the control of each
    decision; after a replacement it calls the inner controller's ``applied`` hook.  The filter's time is
    part of the step's time; a deadline (``max_step_ms``) is the inner controller's, the filter comes on top.
    """

    def __init__(self, inner: Controller, shield: Shield, settings: ShieldOptions):
        # not Controller.__init__: the options, scenario and cost are the inner controller's
        self.inner = inner
        self.shield = shield
        self.settings = settings
        self.name = inner.name  # type: ignore[misc]  # runs are labelled by the registered name
        self.options = inner.options
        self.scenario = inner.scenario
        self.cost = inner.cost
        self.u_min, self.u_max = inner.u_min, inner.u_max
        self.honours_deadline = inner.honours_deadline
        self.recorded_extras = (*inner.recorded_extras, *SHIELD_EXTRAS)
        self._plan_u, self._plan_age, self._deadline, self._first_step = None, 0, None, None

    def reset(self) -> None:
        self.inner.reset()
        self.agents = None

    def observe_agents(self, snapshot: Any) -> None:
        """The moving discs now, for the inner controller and the shield alike."""
        self.agents = snapshot
        self.inner.observe_agents(snapshot)

    def warm_up(self, x0: np.ndarray, max_step_ms: float | None = None) -> None:
        self.inner.warm_up(x0, max_step_ms)

    def solve(self, k: int, x: np.ndarray) -> Decision:
        return self(k, x)

    def __call__(self, k: int, x: np.ndarray, max_step_ms: float | None = None) -> Decision:
        d = self.inner(k, x, max_step_ms)
        x = np.asarray(x, dtype=float)
        c = self.shield.decide(k, x, d.u)
        d.extras["risk"], d.extras["risk_proposed"], d.extras["shielded"] = c.risk, c.risk_proposed, c.shielded
        if c.shielded:
            d.u = c.u
            d.status = f"{d.status}; shielded (risk {c.risk_proposed:.3g} > {c.risk_applied:.3g})"
            plan = self.inner.applied(k, x, c.u)
            if plan is not None:
                d.plan = plan
        return d

    def summarize_extras(self, extras: dict[str, list]) -> dict[str, Any]:
        """The inner controller's summary, with the interventions counted and the risk's largest value."""
        flags = [bool(v) for v in extras.get("shielded", []) if v != ""]
        risk = [float(v) for v in extras.get("risk", []) if v != ""]
        s = self.settings
        return {
            **self.inner.summarize_extras(extras),
            "shield_interventions": int(sum(flags)),
            "shield": {
                "provider": s.shield,
                "eps": s.shield_eps,
                "slack": s.shield_slack,
                "horizon": s.shield_horizon,
                "interventions": int(sum(flags)),
                "max_risk": max(risk) if risk else None,
                "mean_risk": float(np.mean(risk)) if risk else None,
            },
        }


def shield_settings(controller: Controller) -> ShieldOptions | None:
    """The controller's shield options, where it declares them and asks for a shield; else None."""
    o = controller.options
    return o if isinstance(o, ShieldOptions) and o.shielded else None


def scenario_risk(scenario: Scenario, settings: ShieldOptions, owner: str, policy: str | None = None) -> RiskModel:
    """The provider's risk model of ``scenario`` for ``settings`` (``shield``, ``shield_horizon``; the policy file
    ``shield_policy``, else ``policy``, else the provider's own source: the cache for ``dp``); a scenario no policy
    can be built for is one :class:`~mpc.errors.OptionError` naming ``owner``."""
    factory = provider("shield", settings.shield, owner)
    source = settings.shield_policy or policy
    model: RiskModel = factory(scenario, owner, policy=source, horizon=settings.shield_horizon)
    return model


def risk_model(controller: Controller, settings: ShieldOptions) -> RiskModel:
    """The provider's risk model for the controller's scenario (``shield_policy``, else the controller's own
    ``policy`` option where it has one, as the policy file); a scenario no policy can be built for is one
    :class:`~mpc.errors.OptionError`."""
    own = policy_file(getattr(controller.options, "policy", None))
    return scenario_risk(controller.scenario, settings, controller.name, own)


def shield_controller(controller: Controller, model: RiskModel | None = None) -> Controller:
    """``controller`` itself without a shield, else wrapped in a :class:`ShieldedController` (``model``: a ready
    risk model instead of the provider's).

    Parameters
    ----------
    controller : Controller
        A built controller.
    model : RiskModel, optional
        The risk model to filter by (default: the provider's for the controller's scenario).

    Returns
    -------
    Controller
        The controller, or its shielded wrapper.
    """
    settings = shield_settings(controller)
    if settings is None:
        return controller
    model = model if model is not None else risk_model(controller, settings)
    R = controller.cost.R
    return ShieldedController(controller, Shield(model, settings.shield_eps, settings.shield_slack, R), settings)
