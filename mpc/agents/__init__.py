"""Moving discs: scheduled movers whose future is known, and social-force pedestrians whose future is not.

- :mod:`~mpc.agents.spec`: the data (:class:`Mover`, :class:`Crowd`, :class:`Walker`, :class:`SocialForce`),
  frozen and validated like the rest of a scenario;
- :mod:`~mpc.agents.world`: one run's moving world (:class:`AgentWorld`): the snapshot a controller is given each
  step, the motion over a step in substeps, and contact judged on the continuous motion (:func:`closest_approach`);
- :mod:`~mpc.agents.predict`: what a controller makes of a snapshot (:class:`AgentForecast`: centres and
  covariances at the half steps of its horizon), by a predictor provider (``cv``, ``frozen``, ``known``);
- :mod:`~mpc.agents.track`: what a run records and the agent metrics.
"""

from .predict import AgentForecast, ConstantVelocity, Frozen, Known, Predictor, make_predictor
from .spec import CROWD_STREAM, Crowd, Mover, SocialForce, Walker, crowd_from, movers_from
from .world import AgentSnapshot, AgentWorld, StepMotion, closest_approach

__all__ = [
    "CROWD_STREAM",
    "AgentForecast",
    "ConstantVelocity",
    "Frozen",
    "Known",
    "Predictor",
    "make_predictor",
    "AgentSnapshot",
    "AgentWorld",
    "Crowd",
    "Mover",
    "SocialForce",
    "StepMotion",
    "Walker",
    "closest_approach",
    "crowd_from",
    "movers_from",
]
