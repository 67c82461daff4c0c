"""The toolkit in the reinforcement-learning ecosystem: a Gymnasium environment, every controller as a policy,
the safety shield as a wrapper for any agent.

Importing this package registers the environment ``mpc_track/Tracking-v0`` with Gymnasium::

    import gymnasium
    import mpc.gym  # registers mpc_track/Tracking-v0

    env = gymnasium.make("mpc_track/Tracking-v0", family="gate", instance=0)
    agent = mpc.gym.policy("osqp", env)                  # any registered controller or variant
    shielded = mpc.gym.ShieldWrapper(env, eps=0.001, horizon=20)

(``gymnasium.make("mpc.gym:mpc_track/Tracking-v0", ...)`` imports it by itself.)  It needs the optional
dependency ``gymnasium`` (``pip install "mpc-track[gym]"``).  The environment and its spaces:
:mod:`mpc.gym.env`; the policies: :mod:`mpc.gym.policy`; the wrapper: :mod:`mpc.gym.wrapper`; episodes and the
filter's figures: :mod:`mpc.gym.episodes`.
"""

from __future__ import annotations

try:
    import gymnasium
except ImportError as exc:  # pragma: no cover - the message is the point
    raise ImportError(
        'mpc.gym needs gymnasium, an optional dependency: pip install "mpc-track[gym]" (or pip install gymnasium)'
    ) from exc

from .env import EnvOptions, TrackingEnv
from .episodes import Episode, filter_metrics, run_episode
from .policy import ControllerPolicy, RandomAgent, policy
from .wrapper import ShieldWrapper

#: the environment's Gymnasium id
ENV_ID = "mpc_track/Tracking-v0"

if ENV_ID not in gymnasium.registry:
    gymnasium.register(id=ENV_ID, entry_point="mpc.gym.env:TrackingEnv")

__all__ = [
    "ENV_ID",
    "ControllerPolicy",
    "EnvOptions",
    "Episode",
    "RandomAgent",
    "ShieldWrapper",
    "TrackingEnv",
    "filter_metrics",
    "policy",
    "run_episode",
]
