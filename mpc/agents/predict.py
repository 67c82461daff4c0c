r"""Predictors: an :class:`~mpc.agents.world.AgentSnapshot` turned into each agent's centres and covariances over a
controller's horizon.

A controller is told the agents' measured positions ``p`` and velocities ``v`` at ``t_k``, never a pedestrian's
future.  A predictor makes of them an :class:`AgentForecast` at the half steps ``tau_j = j dt / 2``,
``j = 0..2T`` (even ``j``: the stages ``t = j / 2`` the MPC plans; odd ``j``: the midpoints of its steps, where
the robot's straight segment is checked too): a centre ``c_j`` and a covariance ``Sigma_j`` per agent.

- ``"cv"`` (the default): constant velocity, ``c_j = p + v tau_j``, with an isotropic covariance growing along
  the horizon, ``Sigma_j = s(tau_j)^2 I``,

      s(tau)^2 = std0^2 + (drift tau)^2 + (turn tau^2 / 2)^2

  (``std0``: the measurement's spread; ``drift``: a change of velocity, m/s; ``turn``: of acceleration, m/s^2);
- ``"frozen"``: each agent held where it was measured (``c_j = p``, ``Sigma_j = std0^2 I``), the literature's
  simplest answer, kept to compare against;
- scheduled movers (:class:`~mpc.agents.spec.Mover`) are never predicted: their future is part of the scenario, so
  every predictor gives their exact centres and zero covariance (``"known"`` does only that, and refuses a scenario
  with pedestrians, whose future no controller knows).

A predictor is a provider of kind ``"predictor"`` (:mod:`mpc.plugins`): a factory
``(scenario, owner, **options) -> Predictor``, found by :func:`make_predictor`.  This module registers the three
built-ins; another package adds its own the same way::

    from mpc.plugins import register_provider
    register_provider("predictor", "mine", lambda scenario, owner, **options: MyPredictor(**options))

A forecast is the interface the controllers read (the MPCs' agent constraints, the shield's agent term): per agent
its centres at the half steps, an isotropic or full covariance, its radius and whether it is a scheduled mover.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from ..errors import OptionError
from ..plugins import provider, register_provider
from .world import AgentSnapshot

#: the constant-velocity predictor's defaults (docs/design.md, "Moving agents", says how they were chosen)
CV_STD0 = 0.05
CV_DRIFT = 0.35
CV_TURN = 0.05


@dataclass(frozen=True)
class AgentForecast:
    """Each agent's predicted centre and covariance at the half steps of a horizon.

    Attributes
    ----------
    centers : numpy.ndarray
        ``(n, 2T+1, 2)``: at ``tau_j = j dt / 2``; ``[:, 0]`` is the measured position.
    cov : numpy.ndarray
        ``(n, 2T+1, 2, 2)``.
    radii : numpy.ndarray
        ``(n,)``, metres.
    scheduled : numpy.ndarray
        ``(n,)``: the centres are a scheduled mover's known future (its covariance zero).
    """

    centers: np.ndarray
    cov: np.ndarray
    radii: np.ndarray
    scheduled: np.ndarray

    @property
    def n(self) -> int:
        """How many agents."""
        return len(self.radii)

    @property
    def stages(self) -> np.ndarray:
        """``(n, T+1, 2)``: the centres at the stages ``t = 0..T``."""
        return self.centers[:, 0::2]

    @property
    def midpoints(self) -> np.ndarray:
        """``(n, T, 2)``: the centres at the steps' midpoints ``t + 1/2``, ``t = 0..T-1``."""
        return self.centers[:, 1::2]

    def spread(self) -> np.ndarray:
        """``(n, 2T+1)``: the standard deviation along each forecast's widest direction (the largest eigenvalue
        of ``Sigma_j``, square-rooted): what a chance constraint inflates an agent's disc by, per unit quantile."""
        if not self.n:
            return np.zeros((0, self.centers.shape[1]))
        return np.sqrt(np.maximum(np.linalg.eigvalsh(self.cov)[..., -1], 0.0))


class Predictor(Protocol):
    """What a controller asks a predictor (a ``predictor`` provider's factory returns one)."""

    def predict(self, snapshot: AgentSnapshot, T: int, dt: float) -> AgentForecast:
        """The forecast over ``T`` steps of ``dt`` seconds from ``snapshot``."""
        ...


def half_steps(T: int, dt: float) -> np.ndarray:
    """``(2T+1,)``: the forecast's times ``tau_j = j dt / 2`` from now, seconds."""
    return 0.5 * dt * np.arange(2 * T + 1)


def _scheduled(snapshot: AgentSnapshot, tau: np.ndarray, centers: np.ndarray, cov: np.ndarray) -> None:
    """The scheduled movers' exact futures written over their rows (movers come first), covariance zero."""
    m = int(snapshot.scheduled.sum())
    if m:
        centers[:m] = snapshot.scheduled_future(tau)
        cov[:m] = 0.0


@dataclass(frozen=True)
class ConstantVelocity:
    """``"cv"``: constant velocity with a growing isotropic covariance (the module docstring's ``s(tau)``)."""

    std0: float = CV_STD0
    drift: float = CV_DRIFT
    turn: float = CV_TURN

    def std(self, tau: np.ndarray) -> np.ndarray:
        """``s(tau)``, metres."""
        tau = np.asarray(tau, dtype=float)
        return np.sqrt(self.std0**2 + (self.drift * tau) ** 2 + (0.5 * self.turn * tau**2) ** 2)

    def predict(self, snapshot: AgentSnapshot, T: int, dt: float) -> AgentForecast:
        """The forecast (:class:`Predictor`)."""
        tau = half_steps(T, dt)
        centers = snapshot.positions[:, None, :] + tau[None, :, None] * snapshot.velocities[:, None, :]
        cov = np.zeros((snapshot.n, len(tau), 2, 2))
        s2 = self.std(tau) ** 2
        cov[..., 0, 0] = cov[..., 1, 1] = s2[None, :]
        _scheduled(snapshot, tau, centers, cov)
        return AgentForecast(centers, cov, snapshot.radii.copy(), snapshot.scheduled.copy())


@dataclass(frozen=True)
class Frozen:
    """``"frozen"``: every pedestrian held where it was measured (a baseline to compare against)."""

    std0: float = CV_STD0

    def predict(self, snapshot: AgentSnapshot, T: int, dt: float) -> AgentForecast:
        """The forecast (:class:`Predictor`)."""
        tau = half_steps(T, dt)
        centers = np.repeat(snapshot.positions[:, None, :], len(tau), axis=1)
        cov = np.zeros((snapshot.n, len(tau), 2, 2))
        cov[..., 0, 0] = cov[..., 1, 1] = self.std0**2
        _scheduled(snapshot, tau, centers, cov)
        return AgentForecast(centers, cov, snapshot.radii.copy(), snapshot.scheduled.copy())


@dataclass(frozen=True)
class Known:
    """``"known"``: the scheduled movers' futures; a scenario with pedestrians is refused where it is built."""

    def predict(self, snapshot: AgentSnapshot, T: int, dt: float) -> AgentForecast:
        """The forecast (:class:`Predictor`)."""
        if not snapshot.scheduled.all():
            raise ValueError("predictor 'known' knows only scheduled movers; pedestrians need 'cv' (or 'frozen')")
        tau = half_steps(T, dt)
        centers = np.zeros((snapshot.n, len(tau), 2))
        cov = np.zeros((snapshot.n, len(tau), 2, 2))
        _scheduled(snapshot, tau, centers, cov)
        return AgentForecast(centers, cov, snapshot.radii.copy(), snapshot.scheduled.copy())


BUILTIN = {"cv": ConstantVelocity, "frozen": Frozen, "known": Known}


def builtin_predictor(name: str, **options: Any) -> Predictor:
    """The built-in predictor ``name`` (``"cv"``, ``"frozen"``, ``"known"``) with its options."""
    made: Predictor = BUILTIN[name](**options)
    return made


def _factory(name: str):
    def factory(scenario: Any, owner: str, **options: Any) -> Predictor:
        """The built-in predictor ``name`` for ``scenario`` (``known`` refuses pedestrians, whose future no
        controller knows); a bad option is one :class:`~mpc.errors.OptionError` naming ``owner``."""
        crowd = getattr(scenario, "crowd", None)
        if name == "known" and crowd is not None and crowd.size:
            raise OptionError(
                f"{owner}: predictor=known knows only scheduled movers, and this scenario has pedestrians "
                "([crowd]); use predictor=cv (or frozen)"
            )
        try:
            return builtin_predictor(name, **options)
        except TypeError as exc:
            raise OptionError(f"{owner}: predictor={name}: {exc}") from None

    return factory


def make_predictor(name: str, scenario: Any, owner: str = "", **options: Any) -> Predictor:
    """The predictor provider ``name`` (:mod:`mpc.plugins`, kind ``"predictor"``) built for ``scenario``.

    Parameters
    ----------
    name : str
        ``"cv"``, ``"frozen"``, ``"known"`` or a plugin's name.
    scenario : Scenario
        The scenario it forecasts for.
    owner : str
        The controller asking, for error messages.
    **options
        The predictor's own options (``std0``, ``drift``, ``turn`` for ``cv``).

    Returns
    -------
    Predictor

    Raises
    ------
    OptionError
        An unknown name (the message lists the known ones), or a predictor that refuses the scenario.
    """
    made: Predictor = provider("predictor", name, owner)(scenario, owner, **options)
    return made


for _name in BUILTIN:
    register_provider("predictor", _name, _factory(_name))
