"""Agents for the environment: every registered controller as a policy, and a seeded random agent.

A policy here is a callable ``policy(observation, info) -> action`` bound to one environment.  A controller
acts on the robot's measured state and the step, as in :func:`mpc.simulate.simulate`: :class:`ControllerPolicy`
reads both from the environment it is bound to (``env.unwrapped``, so observation wrappers change nothing), resets
its controller and computes step 0's start-up solve when an episode starts (as ``simulate`` does before its loop),
and, where a wrapper applied another control than the one it proposed (:class:`mpc.gym.ShieldWrapper`), calls the
controller's :meth:`~mpc.controllers.base.Controller.applied` hook before its next step, as a shielded controller
does (:mod:`mpc.controllers.shield`).  So for the same seed the Gymnasium loop and ``simulate`` give the same
trajectory to the last bit, shielded or not.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ..controllers.base import Controller, Decision
from ..errors import OptionError
from .env import TrackingEnv


def tracking_env(env: Any) -> TrackingEnv:
    """The :class:`TrackingEnv` under ``env``'s wrappers (one :class:`OptionError` where there is none)."""
    base = getattr(env, "unwrapped", env)
    if not isinstance(base, TrackingEnv):
        raise OptionError(f"mpc.gym: expected a mpc_track/Tracking-v0 environment, got {type(base).__name__}")
    return base


class ControllerPolicy:
    """A built controller acting in a :class:`TrackingEnv` (module docstring).

    Parameters
    ----------
    controller : Controller
        Built for the environment's scenario (:func:`mpc.registry.make_controller`).
    env : gymnasium.Env
        The environment (wrapped or not) it acts in.
    max_step_ms : float, optional
        Each step's deadline, as ``simulate``'s.
    """

    def __init__(self, controller: Controller, env: Any, max_step_ms: float | None = None):
        self.env = tracking_env(env)
        if controller.scenario.fingerprint() != self.env.scenario.fingerprint():
            raise OptionError(
                f"mpc.gym: {controller.name} was built for scenario {controller.scenario.name!r}, "
                f"the environment runs {self.env.scenario.name!r}"
            )
        self.controller = controller
        self.max_step_ms = max_step_ms
        #: the last step's decision (status, plan, extras), for a caller who wants more than the action
        self.decision: Decision | None = None
        self._episode = -1
        self._k = -1
        self._proposed: np.ndarray | None = None

    @property
    def name(self) -> str:
        return self.controller.name

    def __call__(self, observation: Any = None, info: Any = None) -> np.ndarray:
        """The controller's control at the environment's current step and state (``observation`` and ``info`` are
        not read: the controller measures the state itself)."""
        env, c = self.env, self.controller
        plant = env.plant
        k = plant.k
        if self._episode != env.episode:
            c.reset()
            if k == 0:
                c.observe_agents(plant.snapshot())
                c.warm_up(plant.state, self.max_step_ms)
            self._episode = env.episode
        elif self._proposed is not None and k == self._k + 1:
            applied = plant.controls[self._k]
            if not np.array_equal(applied, self._proposed):
                c.applied(self._k, plant.states[self._k], applied.copy())
        c.observe_agents(plant.snapshot())
        d = c(k, plant.state, max_step_ms=self.max_step_ms)
        self.decision, self._k, self._proposed = d, k, np.array(d.u, dtype=float)
        return self._proposed.copy()


def policy(name: str, env: Any, max_step_ms: float | None = None, **options: Any) -> ControllerPolicy:
    """A registered controller, or a variant (``"osqp-gpi"``, ``"ipopt[terminal=gpi]"``, ``"baseline[shield=dp]"``),
    as a policy of ``env``.

    Parameters
    ----------
    name : str
        A registered solver or a variant's text (``mpc-track solvers`` lists them).
    env : gymnasium.Env
        A ``mpc_track/Tracking-v0`` environment, wrapped or not; the controller is built for its scenario.
    max_step_ms : float, optional
        Each step's deadline, as ``simulate``'s.
    **options
        The controller's options (a variant's bracketed ones win), as :func:`mpc.registry.make_controller`.

    Returns
    -------
    ControllerPolicy
        ``policy(observation, info) -> action``.

    Raises
    ------
    UnknownSolverError, OptionError
        As :func:`mpc.registry.make_controller`.
    """
    from ..experiments import solver_spec
    from ..registry import make_controller

    spec = solver_spec(name)
    base = tracking_env(env)
    controller = make_controller(spec.solver, base.scenario, **{**options, **dict(spec.options)})
    return ControllerPolicy(controller, env, max_step_ms)


class RandomAgent:
    """Uniformly random actions over the environment's action space, from its own seeded generator.

    Parameters
    ----------
    env : gymnasium.Env
        The environment whose action space it samples.
    seed : int, optional
        The generator's seed (the same seed, the same actions).
    """

    name = "random"

    def __init__(self, env: Any, seed: int | None = None):
        space = env.action_space
        self.low, self.high = np.asarray(space.low, dtype=float), np.asarray(space.high, dtype=float)
        self.rng = np.random.default_rng(seed)

    def __call__(self, observation: Any = None, info: Any = None) -> np.ndarray:
        return self.rng.uniform(self.low, self.high)
