r"""Moving agents in the MPCs: the option group, each step's per-stage slots, and the agents' cost of a plan.

Each step the controller is told the agents as measured (:attr:`Controller.agents
<mpc.controllers.base.Controller.agents>`: positions and velocities, never a pedestrian's future) and its
predictor (``predictor``, a provider of kind ``"predictor"``: :mod:`mpc.agents.predict`) makes of them a
forecast at the half steps ``tau_j = j dt / 2`` of the horizon: agent ``i``'s centre ``c_ij`` and the spread
``sigma_ij`` of its covariance (the square root of its largest eigenvalue; zero for a scheduled mover, whose
future is known).  The MPC keeps its plan out of each agent's *kept-out disc*

    R_ij = r_i + agent_margin + agent_quantile * sigma_ij

(``r_i``: the agent's radius; the robot is a point), which grows along the horizon with the forecast's spread:
the chance-style inflation of a Gaussian forecast at the quantile ``agent_quantile`` (in standard deviations),
so that a plan keeps further from where a walker may have turned by then.  Two kinds of rows:

* **stages** ``t = 1..T``: the plan's position ``p_t`` outside ``R_{i, 2t}`` about ``c_{i, 2t}``;
* **midpoints** (``agent_midpoints``) of the steps ``t = 0..T-1``: the straight segment's midpoint
  ``(p_t + p_{t+1}) / 2`` outside ``R_{i, 2t+1}`` about ``c_{i, 2t+1}``, the agent at the half step, so that a
  plan does not cut through a walker between two samples (the run's contact is judged on the continuous motion).

**Slots.**  The MPCs' problems are built once with a fixed number of rows, so each stage (and each step's
midpoint) has ``agent_slots`` of them: per stage the agents nearest the nominal plan (the smallest
``||p^_t - c_{i, 2t}|| - R_{i, 2t}``; midpoints against the nominal's midpoints), in index order
(:func:`~mpc.geometry.nearest_slots`).  A slot with no agent to hold (fewer agents than slots) is *unused*:
the QP leaves its row inactive (lower bound ``-inf``), the NLP parks it far away (:data:`PARK_DISTANCE` from the
robot, radius 0).  A :class:`AgentStages` is one step's slots.

**Softening.**  Every agent row is softened by a slack of its own (the NLP's rows for step 0's midpoint share
stage 1's slacks: that step starts at the measured state) at ``agent_penalty_ratio`` times the static discs'
penalty: where dodging a walker and keeping off a disc cannot both be had, the plan gives way on the walker, never
on the disc.  The QP's rows are the tangent half-spaces ``a . p + sigma >= a . c + R`` with ``a`` the unit normal
from the centre to the nominal point (the linearisation of ``||p - c|| >= R``, conservative as for a disc); the NLP's
are ``||p - c||^2 - R^2 + sigma >= 0``.

**Yield** (``agent_yield``, :meth:`AgentStages.intrudes`): the MPC stops (``v = 0``, the turn kept) where its first
step's straight segment comes within ``r_i + agent_margin`` of an agent's forecast over the step (piecewise linear
through its centres at ``0, dt/2, dt``) and closer, by more than :data:`YIELD_TOL`, than staying put.

**The agents' cost of a plan** (:meth:`AgentStages.plan_cost`): what the guided MPCs' check
(:class:`~mpc.controllers.guide.GuideCheck`) and the candidate plans' choice add to a rolled-out plan's cost:
``penalty`` per metre it goes into any agent's kept-out disc (every agent, not only the slots) and
:data:`~mpc.controllers.candidates.COLLISION_COST` per metre into the agent itself, at the stages and, with
midpoints, the steps' midpoints, so that neither prefers a plan that walks into a predicted pedestrian.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from ..agents.predict import AgentForecast, Predictor, make_predictor
from ..agents.world import AgentSnapshot, closest_approach
from ..errors import OptionError
from ..geometry import nearest_slots
from ..options import Options, option
from ..plugins import provider_names
from ..scenario import Scenario
from .candidates import COLLISION_COST

#: the NLP parks an unused slot's centre this far (m) from the measured robot, with radius 0: inactive
PARK_DISTANCE = 100.0
#: a first step intrudes on an agent (:meth:`AgentStages.intrudes`) when it goes this much (m) deeper than staying
YIELD_TOL = 1e-3


@dataclass(frozen=True)
class AgentOptions(Options):
    """The moving agents' options, a group of every MPC's options (the module docstring's maths)."""

    GROUP: ClassVar[str] = "moving agents"

    predictor: str = option(
        "cv",
        "what the MPC makes of the measured agents: a predictor provider, 'cv' (constant velocity, spread growing "
        "along the horizon), 'frozen' (held where measured), 'known' (scheduled movers only) or a plugin's",
    )
    agent_slots: int = option(
        4,
        "agents kept out per stage (and per step's midpoint): the nearest to the nominal plan; 0: the MPC "
        "ignores the moving agents",
        minimum=0,
    )
    agent_margin: float = option(0.15, "clearance (m) kept from an agent's disc, beyond its radius", minimum=0.0)
    agent_quantile: float = option(
        0.5,
        "an agent's kept-out disc grows by this many standard deviations of its forecast's spread at each stage",
        minimum=0.0,
    )
    agent_stages: int = option(
        10, "stages (and steps' midpoints) whose plan keeps out of the agents, from the first", minimum=1
    )
    agent_midpoints: bool = option(
        True, "also keep each step's straight-segment midpoint out of the agents' discs at the half step"
    )
    agent_yield: bool = option(
        True,
        "stop (v = 0) where the plan's first step would go deeper into an agent's kept-out disc than staying put",
    )
    agent_penalty_ratio: float = option(
        0.1,
        "the agents' slack penalty as a fraction of the static discs' (qp_slack_penalty, nlp_slack_penalty): "
        "a plan gives way on a walker before a disc",
        minimum=0.0,
        maximum=1.0,
        exclusive="minimum",
    )

    @property
    def agents_on(self) -> bool:
        """Whether the MPC keeps out of the moving agents at all."""
        return self.agent_slots > 0

    def validate(self) -> None:
        super().validate()
        known = provider_names("predictor")
        if self.predictor not in known:
            raise OptionError(f"predictor: must be one of {', '.join(known)}, got {self.predictor!r}")
        self.inert(
            (
                "predictor",
                "agent_margin",
                "agent_quantile",
                "agent_stages",
                "agent_midpoints",
                "agent_yield",
                "agent_penalty_ratio",
            ),
            self.agents_on,
            "with agent_slots=0 (the MPC ignores the moving agents)",
            "set agent_slots > 0",
        )


def spread(forecast: AgentForecast) -> np.ndarray:
    """``(n, 2T+1)``: each forecast's spread, the square root of its covariance's largest eigenvalue (the 2x2
    closed form ``(a + d) / 2 + sqrt(((a - d) / 2)^2 + b^2)``: :meth:`AgentForecast.spread`'s value, vectorised
    without an eigen-solver)."""
    cov = forecast.cov
    a, b, d = cov[..., 0, 0], cov[..., 0, 1], cov[..., 1, 1]
    half = 0.5 * (a - d)
    return np.sqrt(np.maximum(0.5 * (a + d) + np.sqrt(half * half + b * b), 0.0))


@dataclass(frozen=True)
class AgentStages:
    """One control step's agent rows (the first ``R = agent_stages`` stages, ``K`` slots) and their forecast.

    Attributes
    ----------
    centers, radii, active : numpy.ndarray
        ``(R, K, 2)``, ``(R, K)``, ``(R, K)``: row ``t`` is stage ``t + 1``: the slot's agent's centre and
        kept-out radius there, and whether the slot holds an agent.
    mid_centers, mid_radii, mid_active : numpy.ndarray or None
        The same for the midpoints of steps ``t = 0..R-1`` (None without ``agent_midpoints``).
    forecast : AgentForecast
        Every agent's forecast (:meth:`plan_cost` judges against all of them).
    kept_out : numpy.ndarray
        ``(n, 2T+1)``: every agent's kept-out radius at each half step.
    """

    centers: np.ndarray
    radii: np.ndarray
    active: np.ndarray
    mid_centers: np.ndarray | None
    mid_radii: np.ndarray | None
    mid_active: np.ndarray | None
    forecast: AgentForecast
    kept_out: np.ndarray
    margin: float = 0.0  #: ``agent_margin`` (the yield's clearance beyond an agent's radius)

    @property
    def midpoints(self) -> bool:
        """Whether the steps' midpoints are kept out too."""
        return self.mid_centers is not None

    def groups(self) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
        """``(centers, radii, active)`` of the stage rows, then (with midpoints) of the midpoint rows."""
        out = [(self.centers, self.radii, self.active)]
        if self.mid_centers is not None and self.mid_radii is not None and self.mid_active is not None:
            out.append((self.mid_centers, self.mid_radii, self.mid_active))
        return out

    def violations(self, positions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """How far plans go into every agent's kept-out disc, and into the agent itself (m, summed).

        Parameters
        ----------
        positions : numpy.ndarray
            ``(n_plans, T+1, 2)`` each plan's positions at the stages ``0..T``.

        Returns
        -------
        kept_out, bodies : numpy.ndarray
            ``(n_plans,)`` each: the depths into the kept-out discs and into the agents' own discs, summed over
            the stages ``1..T``, the midpoints (with ``agent_midpoints``) and the agents.
        """
        f = self.forecast
        P = positions[:, 1:, None, :]  # (plans, T, 1, 2)
        d = np.sqrt(((P - f.stages[:, 1:].transpose(1, 0, 2)[None]) ** 2).sum(-1))  # (plans, T, n)
        R = self.kept_out[:, 2::2].T[None]  # (1, T, n)
        inside = np.maximum(R - d, 0.0).sum((1, 2))
        body = np.maximum(f.radii - d, 0.0).sum((1, 2))
        if self.midpoints:
            M = 0.5 * (positions[:, :-1] + positions[:, 1:])[:, :, None, :]
            dm = np.sqrt(((M - f.midpoints.transpose(1, 0, 2)[None]) ** 2).sum(-1))
            inside = inside + np.maximum(self.kept_out[:, 1::2].T[None] - dm, 0.0).sum((1, 2))
            body = body + np.maximum(f.radii - dm, 0.0).sum((1, 2))
        return inside, body

    def intrudes(self, x: np.ndarray, u: np.ndarray, dt: float) -> bool:
        """Whether the first step of control ``u`` from state ``x`` drives into a predicted agent: its straight
        segment comes within ``r_i + agent_margin`` of an agent's forecast over the step (after the step's start)
        and closer by more than :data:`YIELD_TOL` than staying put would (:func:`first_step_gaps`)."""
        f = self.forecast
        if not f.n:
            return False
        gap, tau = first_step_gaps(x, u, dt, f)
        stay, _ = first_step_gaps(x, np.zeros(2), dt, f)
        clear = f.radii + self.margin
        return bool(np.any((tau > 0) & (gap < clear) & (gap < stay - YIELD_TOL)))

    def plan_cost(self, X: np.ndarray, penalty: float) -> np.ndarray:
        """``(n_plans,)``: the agents' cost of plans with states ``X`` ``(n_plans, T+1, >=2)``: ``penalty`` per metre
        into the kept-out discs, :data:`~mpc.controllers.candidates.COLLISION_COST` per metre into the agents."""
        inside, body = self.violations(np.asarray(X)[..., :2])
        return penalty * inside + COLLISION_COST * body


class AgentPlanner:
    """A controller's view of the moving agents: its predictor, and each step's :class:`AgentStages`.

    Parameters
    ----------
    scenario
        The problem: its agents (none: the planner is off and every MPC is as without this module).
    T
        The horizon.
    options
        The controller's :class:`AgentOptions`.
    owner
        The controller's name, for error messages.
    """

    def __init__(self, scenario: Scenario, T: int, options: AgentOptions, owner: str):
        self.T, self.dt = T, scenario.dt
        self.on = bool(options.agents_on and scenario.has_agents)
        self.slots = options.agent_slots if self.on else 0
        self.margin, self.quantile = options.agent_margin, options.agent_quantile
        self.midpoints = options.agent_midpoints
        self.reach = min(options.agent_stages, T)
        self.ratio = options.agent_penalty_ratio
        self.yields = options.agent_yield
        self.predictor: Predictor | None = make_predictor(options.predictor, scenario, owner) if self.on else None

    def stages(self, snapshot: AgentSnapshot | None, positions: np.ndarray) -> AgentStages | None:
        """This step's slots about the nominal plan's positions ``(T+1, >=2)`` (world frame), from the agents as
        measured; None where the planner is off or nothing was measured (the rows stay inactive)."""
        if not self.on or snapshot is None or self.predictor is None:
            return None
        T, K, R = self.T, self.slots, self.reach
        f = self.predictor.predict(snapshot, T, self.dt)
        kept_out = f.radii[:, None] + self.margin + self.quantile * spread(f) if f.n else np.zeros((0, 2 * T + 1))
        p = np.asarray(positions, dtype=float)[: R + 1, :2]
        centers, radii, active = _slots(p[1:], f.stages[:, 1 : R + 1], kept_out[:, 2 : 2 * R + 1 : 2], K)
        mc = mr = ma = None
        if self.midpoints:
            mc, mr, ma = _slots(0.5 * (p[:-1] + p[1:]), f.midpoints[:, :R], kept_out[:, 1 : 2 * R : 2], K)
        return AgentStages(centers, radii, active, mc, mr, ma, forecast=f, kept_out=kept_out, margin=self.margin)


def first_step_gaps(x: np.ndarray, u: np.ndarray, dt: float, forecast: AgentForecast) -> tuple[np.ndarray, np.ndarray]:
    """The least distance between the robot on its first step's straight segment (control ``u`` from ``x``) and each
    agent's forecast over the step (piecewise linear through its centres at ``0, dt/2, dt``), and when, as a
    fraction of the step (:func:`mpc.agents.world.closest_approach`)."""
    p0 = np.asarray(x[:2], dtype=float)
    step = dt * float(u[0]) * np.array([np.cos(x[2]), np.sin(x[2])])
    robot = p0 + np.array([0.0, 0.5, 1.0])[:, None] * step
    return closest_approach(robot, forecast.centers[:, :3].transpose(1, 0, 2))


def _slots(points: np.ndarray, centers: np.ndarray, radii: np.ndarray, K: int) -> tuple[np.ndarray, ...]:
    """Per point ``t`` (``(T, 2)``) the ``K`` agents (centres ``(n, T, 2)``, radii ``(n, T)``) nearest by the
    gap to their kept-out disc: ``(T, K, 2)`` centres, ``(T, K)`` radii and which slots hold an agent."""
    T, n = len(points), len(centers)
    c = centers.transpose(1, 0, 2)  # (T, n, 2)
    r = radii.T  # (T, n)
    out_c, out_r = np.zeros((T, K, 2)), np.zeros((T, K))
    active = np.zeros((T, K), dtype=bool)
    if n == 0:
        return out_c, out_r, active
    if n > K:
        rel = points[:, None, :] - c
        idx = nearest_slots(np.sqrt((rel * rel).sum(-1)) - r, K)
        c, r = np.take_along_axis(c, idx[..., None], axis=1), np.take_along_axis(r, idx, axis=1)
        n = K
    out_c[:, :n], out_r[:, :n], active[:, :n] = c, r, True
    return out_c, out_r, active


def parked(stages: AgentStages | None, T: int, K: int, robot: np.ndarray, midpoints: bool) -> np.ndarray:
    """The NLP's agent parameters of a step: per stage ``t = 1..T`` (``T``: the stages with agent rows) and slot,
    ``(c_x, c_y, R)``, then (with midpoints) the same for the steps ``t = 0..T-1``, each block ``(3 K, T)``
    column-major as casadi's ``vec`` reads it; an unused slot (or every slot, without ``stages``) parked
    :data:`PARK_DISTANCE` from ``robot`` with radius 0."""
    far = np.asarray(robot, dtype=float)[:2] + np.array([PARK_DISTANCE, 0.0])
    groups = [None] * (2 if midpoints else 1) if stages is None else stages.groups()
    blocks = []
    for group in groups:
        block = np.empty((T, K, 3))
        block[..., :2], block[..., 2] = far, 0.0
        if group is not None:
            c, r, a = group
            block[a, :2], block[a, 2] = c[a], r[a]
        blocks.append(block.reshape(T, 3 * K).ravel())  # column t of (3K, T) = stage t's slots
    return np.concatenate(blocks)
