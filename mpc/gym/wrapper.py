r"""The safety shield as a Gymnasium wrapper: the filter of :mod:`mpc.controllers.shield` on any agent's actions.

:class:`ShieldWrapper` puts the shield between an agent (random, learned, a controller, a person at the
keyboard) and the environment: at step ``k`` and state ``x`` the agent's action, clipped to the bounds, is the
proposal ``u_p``; the shield applies ``u_p`` where ``Q_F(x, u_p) <= max(eps, F*(x) + slack)`` and otherwise the
admissible control nearest to it in the tracking cost's ``R`` (:class:`~mpc.controllers.shield.Shield`, the
same rule and risk model as ``--shield dp``).  ``eps = 1`` lets every action through: the episode is the
unwrapped one, bit for bit.

Info
----
Every step adds ``risk`` (``F*(x)``, the least failure probability at the state), ``risk_proposed``
(``Q_F(x, u_p)``), ``risk_applied`` (``Q_F`` of the applied control), ``intervened``, ``proposed_action``,
``correction`` (``||u - u_p||_R = sqrt((u - u_p)' R (u - u_p))``, 0 where it passed) and ``shield_ms`` (the
wrapper's own time this step: everything but the inner environment's step).  At the episode's end ``shield``
holds the episode's filter figures, those safe-control-gym reports for its safety filters: ``corrections``
(steps it intervened at), ``correction_total`` and ``correction_max`` (in ``R``'s norm), ``violations`` (the
steps that ended in a collision) and ``steps``.  The figures against the unfiltered episode (violations
without the filter, the tracking cost's change) need that episode too: :func:`mpc.gym.filter_metrics`.
"""

from __future__ import annotations

import math
import time
from typing import Any, SupportsFloat

import gymnasium
import numpy as np

from ..controllers.shield import (
    DEFAULT_AGENT_EPS,
    DEFAULT_HORIZON,
    RiskModel,
    Shield,
    ShieldOptions,
    agent_forecast,
    agent_predictor,
    scenario_risk,
)
from ..errors import OptionError
from ..plugins import provider_names
from .policy import tracking_env

OWNER = "ShieldWrapper"
#: the wrapper's defaults, chosen for agents that know nothing of the discs (a random agent and ``baseline``) on the
#: tuning cases (docs/design.md, "Gymnasium environment"): a budget and slack a hundredth of the controllers' shield
#: (``shield_eps = shield_slack = 0.001``), the same look-ahead
WRAPPER_EPS = 1e-5
WRAPPER_SLACK = 1e-5
WRAPPER_HORIZON = DEFAULT_HORIZON


def default_provider() -> str:
    """The installed shield provider (:mod:`mpc.plugins`, kind ``"shield"``), where there is exactly one."""
    names = provider_names("shield")
    if len(names) != 1:
        found = ", ".join(names) or "none"
        raise OptionError(f"{OWNER}: provider: name the shield provider to use (installed: {found})")
    return names[0]


class ShieldWrapper(gymnasium.Wrapper):
    """The safety shield on any agent of a ``mpc_track/Tracking-v0`` environment (module docstring).

    Parameters
    ----------
    env : gymnasium.Env
        The environment, wrapped or not.
    eps : float
        The risk budget in ``(0, 1]``: an action whose failure probability is at most this passes (default
        :data:`WRAPPER_EPS`; ``--shield dp``'s own default, for the controllers, is 0.001).
    horizon : int
        The look-ahead ``H`` in steps (discount ``1 - 1/H``).
    slack : float
        An action whose failure probability is within this of the least achievable passes (default
        :data:`WRAPPER_SLACK`).
    provider : str, optional
        The shield provider (default: the one installed, ``dp`` with this toolkit).
    policy : str, optional
        The GPI policy file the provider reads (default: the provider's cache, as ``--shield dp``).
    model : RiskModel, optional
        A ready risk model instead of the provider's.
    agent_eps : float
        Among moving agents, the agent term's budget (the controllers' ``shield_agent_eps``,
        :mod:`mpc.controllers.shield`): an action whose chance of meeting an agent is at most this passes.

    Raises
    ------
    OptionError
        A value out of its bounds, no such provider, or a scenario no risk model can be built for.
    """

    def __init__(
        self,
        env: gymnasium.Env,
        eps: float = WRAPPER_EPS,
        horizon: int = WRAPPER_HORIZON,
        slack: float = WRAPPER_SLACK,
        provider: str | None = None,
        policy: str | None = None,
        model: RiskModel | None = None,
        agent_eps: float = DEFAULT_AGENT_EPS,
    ):
        super().__init__(env)
        self.tracking = tracking_env(env)
        settings = ShieldOptions.build(
            OWNER,
            {
                "shield": provider or default_provider(),
                "shield_eps": eps,
                "shield_slack": slack,
                "shield_horizon": horizon,
                "shield_policy": policy,
                "shield_agent_eps": agent_eps,
            },
        )
        self.settings = settings
        scenario = self.tracking.scenario
        model = model if model is not None else scenario_risk(scenario, settings, OWNER)
        self.shield = Shield(model, settings.shield_eps, settings.shield_slack, self.tracking.cost.R, agent_eps)
        self.predictor = agent_predictor(scenario, settings, model, OWNER)
        self._pedestrians_only = bool(getattr(model, "sees_movers", False))
        R = np.asarray(self.tracking.cost.R, dtype=float)
        self._R = ((float(R[0, 0]), float(R[0, 1])), (float(R[1, 0]), float(R[1, 1])))
        self._episode = _EpisodeFigures()

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[Any, dict]:
        """The inner environment's reset; the episode's filter figures start again."""
        self._episode = _EpisodeFigures()
        return self.env.reset(seed=seed, options=options)

    def step(self, action: Any) -> tuple[Any, SupportsFloat, bool, bool, dict]:
        """Filter ``action`` (clipped to the bounds), then step the inner environment with the applied control.

        Returns
        -------
        tuple
            The inner environment's ``(observation, reward, terminated, truncated, info)``, the info with the
            module docstring's shield entries.
        """
        t0 = time.perf_counter()
        base = self.tracking
        base.check_running()
        u_p = base.clip_action(action)
        plant = base.plant
        steps = self.settings.shield_agent_steps
        forecast = agent_forecast(self.predictor, plant.snapshot(), steps, plant.scenario.dt, self._pedestrians_only)
        c = self.shield.decide(plant.k, plant.state, u_p, forecast)
        correction = 0.0
        if c.shielded:
            (r00, r01), (r10, r11) = self._R
            d0, d1 = float(c.u[0] - u_p[0]), float(c.u[1] - u_p[1])
            correction = math.sqrt(max(r00 * d0 * d0 + (r01 + r10) * d0 * d1 + r11 * d1 * d1, 0.0))
        t1 = time.perf_counter()
        obs, reward, terminated, truncated, info = self.env.step(c.u)
        t2 = time.perf_counter()
        ep = self._episode
        ep.add(c.shielded, correction, bool(info.get("collision", False)))
        info.update(
            risk=c.risk,
            risk_proposed=c.risk_proposed,
            risk_applied=c.risk_applied,
            intervened=c.shielded,
            proposed_action=u_p,
            correction=correction,
        )
        if terminated or truncated:
            info["shield"] = ep.as_dict()
        info["shield_ms"] = 1e3 * ((t1 - t0) + (time.perf_counter() - t2))
        return obs, reward, terminated, truncated, info


class _EpisodeFigures:
    """The filter's running figures over one episode."""

    __slots__ = ("corrections", "correction_total", "correction_max", "violations", "steps")

    def __init__(self) -> None:
        self.corrections, self.violations, self.steps = 0, 0, 0
        self.correction_total, self.correction_max = 0.0, 0.0

    def add(self, intervened: bool, correction: float, collision: bool) -> None:
        self.steps += 1
        if intervened:
            self.corrections += 1
            self.correction_total += correction
            self.correction_max = max(self.correction_max, correction)
        if collision:
            self.violations += 1

    def as_dict(self) -> dict[str, Any]:
        return {name: getattr(self, name) for name in self.__slots__}
