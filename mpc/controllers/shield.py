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

Moving agents
-------------
Among moving agents (``shield_agents``, on by default) a control also has its agent term ``P_agents(x, u)``, the
risk model's (:meth:`RiskModel.agent_q`; ``dp``'s: :mod:`dp.agent_risk`): the probability, under the agents'
forecast (``shield_predictor``, ``cv`` by default: :mod:`mpc.agents.predict`, the robot's own noise added), that
the control held for ``shield_agent_steps`` steps, then the stop (the safest continuation against the contacts the
robot makes), meets an agent.  The rule has a second budget, ``shield_agent_eps`` (a chance per step that a
contact is one the robot makes), and a control passes when both hold:

    Q_F(x, u) <= tau = max(eps, F*(x) + slack)   and   P_agents(x, u) <= tau_a = max(eps_a, P*_a(x) + slack)

(``P*_a``: the least agent term over the fine set, 0 wherever stopping is among it: a stopped robot meets no one by
its own motion).  A rejected proposal is replaced, as above, by the nearest candidate in ``R``'s norm that passes
both, the candidates the fine set and the segment to the safest control ``u_s = argmin max(Q_F / tau, P_agents /
tau_a)``, which slows, turns away or stops; where no candidate passes both, ``u_s`` itself.  The two risks are
kept apart, not combined as ``1 - (1 - Q_F)(1 - P_agents)``: one budget would tie the agents' to the discs'
(``eps = 0.001``, chosen for discs), under which the robot stops for every walker within a metre; docs/design.md
("Moving agents") has the figures.  Without agents ``P_agents = 0`` and the rule is the one above, bit for bit.
A risk model that holds the scheduled movers itself (``sees_movers``: ``dp``'s, whose policy's stages carry them)
is given the pedestrians' forecast only.  Each step then also records ``risk_agents`` (``P_agents(x, u_p)``).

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

from ..agents.predict import AgentForecast, Predictor, make_predictor
from ..agents.world import AgentSnapshot
from ..errors import OptionError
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
#: the step extras a shielded controller records, after its own (and ``risk_agents`` among moving agents)
SHIELD_EXTRAS = ("risk", "risk_proposed", "shielded")
#: the agent term's default look-ahead (steps a control is held before the stop; docs/design.md, "Moving agents")
DEFAULT_AGENT_STEPS = 1
DEFAULT_AGENT_EPS = 0.1
#: the most agent look-ahead steps
MAX_AGENT_STEPS = 20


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
    shield_agents: bool = option(
        True, "among moving agents, add the probability of meeting one under their forecast (false: discs only)"
    )
    shield_agent_eps: float = option(
        DEFAULT_AGENT_EPS,
        "the agent term's budget in [0, 1]: a control whose chance of meeting an agent is at most this passes",
        minimum=0.0,
        maximum=1.0,
    )
    shield_agent_steps: int = option(
        DEFAULT_AGENT_STEPS,
        "the agent term's look-ahead: steps the control is held before the robot stops",
        minimum=1,
        maximum=MAX_AGENT_STEPS,
    )
    shield_predictor: str = option("cv", "the predictor provider of the agent term's forecast (cv, frozen, known)")

    @property
    def shielded(self) -> bool:
        return self.shield != "none"

    def validate(self) -> None:
        super().validate()
        check_provider("shield", self.shield, "shield")
        self.inert(
            (
                "shield_eps", "shield_slack", "shield_horizon", "shield_policy", "shield_agents",
                "shield_agent_eps", "shield_agent_steps", "shield_predictor",
            ),
            self.shielded,
            "without a shield",
            "set shield=dp",
        )  # fmt: skip
        if self.shielded:
            check_provider("predictor", self.shield_predictor, "shield_predictor", none="")
            self.inert(("shield_agent_eps", "shield_agent_steps", "shield_predictor"), self.shield_agents,
                       "with shield_agents=false", "drop them")  # fmt: skip


class RiskModel(Protocol):
    """What a shield asks of its provider (module docstring): ``Q_F`` at a continuous state."""

    #: the fine control set ``U_f`` ``(n, 2)``: ``F*(x) = min`` of :meth:`q` over it
    controls: np.ndarray
    #: the look-ahead ``H`` it was solved for
    horizon: int

    def q(self, k: int, x: np.ndarray, U: np.ndarray) -> np.ndarray:
        """``Q_F(x, u)`` at step ``k`` for each row of ``U`` ``(m, 2)``: ``(m,)`` probabilities in ``[0, 1]``."""
        ...

    # Among moving agents a risk model may also have (both are optional):
    #   sees_movers: bool  -- Q_F holds the scheduled movers (the agent term is given the pedestrians only)
    #   agent_q(k, x, U, forecast) -> (m,)  -- P_agents of each control under an AgentForecast


@dataclass(frozen=True, slots=True)
class ShieldChoice:
    """One step's verdict: the control to apply, whether it replaced the proposal, ``F*(x)``, ``Q(x, u_p)``
    and ``Q(x, u)`` (``Q = Q_F`` without agents), and the agent term of the proposal ``P_agents(x, u_p)``."""

    u: np.ndarray
    shielded: bool
    risk: float
    risk_proposed: float
    risk_applied: float
    risk_agents: float = 0.0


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
    agent_eps : float
        The agent term's budget (the rule's second half, module docstring).
    """

    def __init__(self, model: RiskModel, eps: float, slack: float, R: Any, agent_eps: float = 0.0):
        self.model = model
        self.eps, self.slack, self.agent_eps = float(eps), float(slack), float(agent_eps)
        self.R = np.asarray(R, dtype=float)
        fine = np.asarray(model.controls, dtype=float)
        self._stack = np.vstack([np.zeros((1, 2)), fine])  # row 0: the proposal, then U_f
        self._s = np.arange(1, SEGMENT_POINTS + 1)[:, None] / SEGMENT_POINTS  # (0, 1]: the last is u_s

    def risk(self, k: int, x: np.ndarray, U: np.ndarray, forecast: AgentForecast | None) -> tuple[np.ndarray, ...]:
        """``(Q_F, P_agents)`` of each row of ``U`` (the agent term under ``forecast``; zeros without one)."""
        q = self.model.q(k, x, U)
        if forecast is None or not forecast.n:
            return q, np.zeros(len(U))
        return q, self.model.agent_q(k, x, U, forecast)  # type: ignore[attr-defined]

    def decide(self, k: int, x: np.ndarray, u_p: np.ndarray, forecast: AgentForecast | None = None) -> ShieldChoice:
        """The control to apply at step ``k`` and state ``x`` for the proposal ``u_p``.

        Parameters
        ----------
        k : int
            The step.
        x : ndarray
            ``(3,)`` the measured state.
        u_p : ndarray
            ``(2,)`` the proposed control.
        forecast : AgentForecast, optional
            The moving agents' forecast over the agent term's look-ahead (None: the static risk alone).

        Returns
        -------
        ShieldChoice
            ``u`` is ``u_p`` itself (the same object) when it passes.
        """
        if forecast is None or not forecast.n:
            return self._decide_static(k, x, u_p)
        U = self._stack
        U[0] = u_p
        q, pa = self.risk(k, x, U, forecast)
        q_p, q_f, pa_f = float(q[0]), q[1:], pa[1:]
        least = float(q_f.min())
        tau = max(self.eps, least + self.slack)
        tau_a = max(self.agent_eps, float(pa_f.min()) + self.slack, 1e-12)
        if q_p <= tau and pa[0] <= tau_a:
            return ShieldChoice(u_p, False, least, q_p, q_p, float(pa[0]))
        i = int(np.argmin(np.maximum(q_f / tau, pa_f / tau_a)))  # the safest: Q_F alone without agents
        u_s = U[1 + i]
        segment = u_p + self._s * (u_s - u_p)
        q_seg, pa_seg = self.risk(k, x, segment, forecast)
        ok_f, ok_seg = (q_f <= tau) & (pa_f <= tau_a), (q_seg <= tau) & (pa_seg <= tau_a)
        if not (ok_f.any() or ok_seg.any()):  # nothing within both budgets: the safest control
            return ShieldChoice(u_s.copy(), True, least, q_p, float(q_f[i]), float(pa[0]))
        candidates = np.vstack([U[1:][ok_f], segment[ok_seg]])
        risks = np.concatenate([q_f[ok_f], q_seg[ok_seg]])
        d = candidates - u_p
        j = int(np.argmin(np.einsum("ij,jk,ik->i", d, self.R, d)))
        return ShieldChoice(candidates[j].copy(), True, least, q_p, float(risks[j]), float(pa[0]))

    def _decide_static(self, k: int, x: np.ndarray, u_p: np.ndarray) -> ShieldChoice:
        """:meth:`decide` without agents: the rule on ``Q_F`` alone (the agent term is 0 and its budget always met)."""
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

    def __init__(self, inner: Controller, shield: Shield, settings: ShieldOptions, predictor: Predictor | None = None):
        # not Controller.__init__: the options, scenario and cost are the inner controller's
        self.inner = inner
        self.shield = shield
        self.settings = settings
        self.predictor = predictor
        self.name = inner.name  # type: ignore[misc]  # runs are labelled by the registered name
        self.options = inner.options
        self.scenario = inner.scenario
        self.cost = inner.cost
        self.u_min, self.u_max = inner.u_min, inner.u_max
        self.honours_deadline = inner.honours_deadline
        self.recorded_extras = (*inner.recorded_extras, *SHIELD_EXTRAS, *(("risk_agents",) if predictor else ()))
        self._plan_u, self._plan_age, self._deadline, self._first_step = None, 0, None, None
        self._pedestrians_only = bool(getattr(shield.model, "sees_movers", False))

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

    def forecast(self) -> AgentForecast | None:
        """The agents' forecast over the agent term's look-ahead from the step's snapshot, or None
        (:func:`agent_forecast`)."""
        steps, dt = self.settings.shield_agent_steps, self.scenario.dt
        return agent_forecast(self.predictor, self.agents, steps, dt, self._pedestrians_only)

    def __call__(self, k: int, x: np.ndarray, max_step_ms: float | None = None) -> Decision:
        d = self.inner(k, x, max_step_ms)
        x = np.asarray(x, dtype=float)
        c = self.shield.decide(k, x, d.u, self.forecast())
        d.extras["risk"], d.extras["risk_proposed"], d.extras["shielded"] = c.risk, c.risk_proposed, c.shielded
        if self.predictor is not None:
            d.extras["risk_agents"] = c.risk_agents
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
        out = {
            "provider": s.shield,
            "eps": s.shield_eps,
            "slack": s.shield_slack,
            "horizon": s.shield_horizon,
            "interventions": int(sum(flags)),
            "max_risk": max(risk) if risk else None,
            "mean_risk": float(np.mean(risk)) if risk else None,
        }
        if self.predictor is not None:
            agents = [float(v) for v in extras.get("risk_agents", []) if v != ""]
            out.update(
                agent_eps=s.shield_agent_eps,
                agent_steps=s.shield_agent_steps,
                predictor=s.shield_predictor,
                max_risk_agents=max(agents) if agents else None,
            )
        return {**self.inner.summarize_extras(extras), "shield_interventions": int(sum(flags)), "shield": out}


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
    shield = Shield(model, settings.shield_eps, settings.shield_slack, R, settings.shield_agent_eps)
    return ShieldedController(controller, shield, settings, agent_predictor(controller.scenario, settings, model))


def agent_forecast(
    predictor: Predictor | None, snapshot: AgentSnapshot | None, steps: int, dt: float, pedestrians_only: bool
) -> AgentForecast | None:
    """``predictor``'s forecast of ``snapshot`` over ``steps`` steps (the pedestrians only with ``pedestrians_only``:
    a risk model that holds the movers), or None where there is no predictor or nothing to forecast."""
    if predictor is None or snapshot is None:
        return None
    snap = snapshot
    if pedestrians_only and snap.scheduled.any():
        keep = ~snap.scheduled
        snap = AgentSnapshot(
            snap.t, snap.positions[keep], snap.velocities[keep], snap.radii[keep], snap.scheduled[keep], (), snap.dt
        )
    return predictor.predict(snap, steps, dt) if snap.n else None


def agent_predictor(
    scenario: Scenario, settings: ShieldOptions, model: RiskModel, owner: str = "shield"
) -> Predictor | None:
    """The predictor of the shield's agent term (``shield_predictor``), or None where it has none to do (no agents,
    ``shield_agents=false``, or only movers that the risk model holds itself); a risk model without an agent
    term is one :class:`~mpc.errors.OptionError` where pedestrians need it."""
    if not settings.shield_agents or not scenario.has_agents:
        return None
    pedestrians = scenario.crowd is not None and scenario.crowd.size > 0
    if not pedestrians and getattr(model, "sees_movers", False):
        return None
    if not callable(getattr(model, "agent_q", None)):
        raise OptionError(
            f"{owner}: shield={settings.shield} has no agent term for the scenario's moving agents; "
            "set shield_agents=false (the discs only) or use shield=dp"
        )
    return make_predictor(settings.shield_predictor, scenario, owner)
