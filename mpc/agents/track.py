"""What a run records of its moving discs, and the metrics measured on it.

Contact is judged on the continuous motion (:func:`~mpc.agents.world.closest_approach`): a step's *gap* to an agent
is the least distance between the robot (a point on its straight segment) and the agent's centre over the step,
minus the agent's radius; the robot touches the agent where the gap is negative.  A contact *episode* is a run of
consecutive touching steps with one agent; it counts *while the robot moves* when the robot's commanded speed on the
step it began was above :data:`MOVING_SPEED` (a walker running into a robot at rest is the walker's collision, the
passive-safety notion of Fraichard).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from .world import AgentSnapshot, StepMotion, closest_approach

#: the robot moves (m/s, its commanded ``v``) when a contact begins: the contact counts as the robot's
MOVING_SPEED = 0.05


@dataclass
class AgentTrack:
    """One run's record of its moving discs (``N`` steps, ``n`` agents).

    Attributes
    ----------
    positions : numpy.ndarray
        ``(N+1, n, 2)``: the agents' centres at the samples ``t_k``.
    radii : numpy.ndarray
        ``(n,)``, metres.
    scheduled : numpy.ndarray
        ``(n,)``: the agent is a scheduled mover.
    gap : numpy.ndarray
        ``(N, n)``: each step's least distance from the robot to the agent's edge over the continuous motion
        (negative: inside it).
    velocities : numpy.ndarray
        ``(N+1, n, 2)``: the agents' velocities at the samples (what a controller measured, m/s).
    """

    positions: np.ndarray
    radii: np.ndarray
    scheduled: np.ndarray
    gap: np.ndarray
    velocities: np.ndarray | None = None

    @classmethod
    def empty(cls, steps: int, radii: np.ndarray, scheduled: np.ndarray) -> AgentTrack:
        """A track for ``steps`` steps of the agents with ``radii``, nothing recorded yet."""
        n = len(radii)
        return cls(
            np.full((steps + 1, n, 2), np.nan),
            np.asarray(radii, float),
            np.asarray(scheduled, bool),
            np.full((steps, n), np.nan),
            np.full((steps + 1, n, 2), np.nan),
        )

    @property
    def n(self) -> int:
        """How many agents."""
        return len(self.radii)

    def record(self, k: int, motion: StepMotion) -> None:
        """Step ``k``'s motion: the samples at both ends and the step's gaps."""
        self.positions[k] = motion.agents[0]
        self.positions[k + 1] = motion.agents[-1]
        if self.velocities is not None and motion.velocities is not None:
            self.velocities[k], self.velocities[k + 1] = motion.velocities
        if self.n:
            distance, _ = closest_approach(motion.robot, motion.agents, motion.jumps)
            self.gap[k] = distance - self.radii

    @property
    def contact(self) -> np.ndarray:
        """``(N, n)``: the robot touched the agent during the step."""
        return self.gap < 0

    def nearest(self) -> np.ndarray:
        """``(N,)``: each step's gap to the nearest agent (``inf`` without agents; NaN for a step not run)."""
        if not self.n:
            return np.full(len(self.gap), np.inf)
        out = np.full(len(self.gap), np.nan)
        run = ~np.isnan(self.gap).all(axis=1)
        out[run] = np.nanmin(self.gap[run], axis=1)
        return out

    def snapshot(self, k: int, movers: tuple = (), dt: float = 0.5) -> AgentSnapshot:
        """The agents as a controller measured them at step ``k`` (:class:`~mpc.agents.world.AgentSnapshot`), from
        the record: for figures that draw a forecast after the run."""
        v = self.velocities[k] if self.velocities is not None else np.zeros((self.n, 2))
        return AgentSnapshot(k * dt, self.positions[k], v, self.radii, self.scheduled, tuple(movers), dt)

    def metrics(self, controls: np.ndarray) -> dict[str, Any]:
        """The run's agent metrics (the module docstring's definitions).

        Parameters
        ----------
        controls : numpy.ndarray
            ``(N, 2)``: the applied controls (their ``v`` tells whether the robot moved).

        Returns
        -------
        dict
            ``agent_collisions`` (steps touching any agent), ``agent_contacts`` (contact episodes),
            ``agent_contacts_moving`` (those that began while the robot moved), ``min_agent_distance`` (the least
            gap, metres: negative inside an agent), each also for the scheduled movers and the pedestrians apart
            (``..._movers``, ``..._pedestrians``).
        """
        c = self.contact
        onset = c & ~np.vstack([np.zeros((1, self.n), dtype=bool), c[:-1]])
        moving = np.asarray(controls)[:, 0] > MOVING_SPEED
        out: dict[str, Any] = {}
        for suffix, cols in (("", slice(None)), ("_movers", self.scheduled), ("_pedestrians", ~self.scheduled)):
            cc, oo = c[:, cols], onset[:, cols]
            gap = self.gap[:, cols]
            out[f"agent_collisions{suffix}"] = int(cc.any(axis=1).sum())
            out[f"agent_contacts{suffix}"] = int(oo.sum())
            out[f"agent_contacts_moving{suffix}"] = int((oo & moving[:, None]).sum())
            out[f"min_agent_distance{suffix}"] = float(np.nanmin(gap)) if gap.size else float("inf")
        return out
