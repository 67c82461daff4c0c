"""The moving discs during a run: where they are, what a controller may see, how they move over a step.

:class:`AgentWorld` holds one run's scheduled movers and pedestrians (:mod:`mpc.agents.spec`).  Each control step
the simulator asks it for a :class:`AgentSnapshot` (every agent's measured position and velocity at ``t_k``: what
a controller is told, never a pedestrian's future) and then :meth:`AgentWorld.advance` moves the world to
``t_{k+1}`` in whole substeps, with the robot on its straight segment from ``x_k`` to ``x_{k+1}`` (the discrete
model's motion; reactive walkers see it move).  The :class:`StepMotion` it returns has every agent's and the robot's
position at each substep, and :func:`closest_approach` judges contact on the continuous motion: between two
substeps both move linearly, so their distance is least at a point found in closed form, not only at the samples.

Agents are numbered movers first (in the scenario's order), then the crowd's given walkers, then its random ones.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from ._forces import forces
from .spec import CROWD_STREAM, Crowd, Mover, SocialForce

#: a walker within this of its goal has arrived (metres)
ARRIVAL_RADIUS = 0.5
#: a random walker never starts closer than this to the robot's start (metres, beyond its own radius)
START_CLEARANCE = 1.0


@dataclass(frozen=True)
class AgentSnapshot:
    """The moving discs as measured at one step: what every controller is given.

    Attributes
    ----------
    t : float
        The time, seconds from the run's start.
    positions, velocities : numpy.ndarray
        ``(n, 2)``: centres (m) and velocities (m/s).
    radii : numpy.ndarray
        ``(n,)``, metres.
    scheduled : numpy.ndarray
        ``(n,)`` booleans: the agent is a scheduled mover, whose future :meth:`scheduled_future` gives.
    """

    t: float
    positions: np.ndarray
    velocities: np.ndarray
    radii: np.ndarray
    scheduled: np.ndarray
    movers: tuple[Mover, ...] = ()
    dt: float = 0.5

    @property
    def n(self) -> int:
        """How many agents there are."""
        return len(self.radii)

    def scheduled_future(self, offsets: Sequence[float] | np.ndarray) -> np.ndarray:
        """The scheduled movers' centres ``offsets`` seconds after :attr:`t`: ``(n_movers, len(offsets), 2)``.

        Parameters
        ----------
        offsets : array_like
            Seconds from now.

        Returns
        -------
        numpy.ndarray
            The known future, movers in their order (the agents with :attr:`scheduled` set, which come first).
        """
        times = self.t + np.asarray(offsets, dtype=float)
        if not self.movers:
            return np.zeros((0, len(times), 2))
        return np.stack([m.position(times, self.dt) for m in self.movers])


@dataclass(frozen=True)
class StepMotion:
    """One control step's motion at its substeps ``s = 0..S`` (``times[0] = t_k``, ``times[S] = t_{k+1}``)."""

    times: np.ndarray  #: ``(S+1,)`` seconds
    agents: np.ndarray  #: ``(S+1, n, 2)`` the agents' centres
    robot: np.ndarray  #: ``(S+1, 2)`` the robot's position on its segment
    radii: np.ndarray  #: ``(n,)``
    velocities: np.ndarray | None = None  #: ``(2, n, 2)`` the agents' velocities at ``t_k`` and ``t_{k+1}``
    #: ``(S, n)``: the agent respawned within substep ``s`` (a jump, not a motion: no contact is judged on it)
    jumps: np.ndarray | None = None


def closest_approach(
    robot: np.ndarray, agents: np.ndarray, jumps: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """The least distance between the robot and each agent over a piecewise-linear motion, and when.

    Between substeps ``s`` and ``s + 1`` the offset ``d(tau) = d_s + tau (d_{s+1} - d_s)``, ``tau in [0, 1]``, is
    linear, so ``||d||`` is least at ``tau* = clip(-d_s . D / ||D||^2, 0, 1)`` with ``D = d_{s+1} - d_s``.  A substep
    in which an agent respawned (``jumps``) is no motion: only its two ends count.

    Parameters
    ----------
    robot : numpy.ndarray
        ``(S+1, 2)`` the robot's positions at the substeps.
    agents : numpy.ndarray
        ``(S+1, n, 2)`` the agents' centres at the same substeps.
    jumps : numpy.ndarray, optional
        ``(S, n)`` booleans: agent ``i`` jumped (respawned) within substep ``s``.

    Returns
    -------
    distance : numpy.ndarray
        ``(n,)`` the least centre distance over the step.
    fraction : numpy.ndarray
        ``(n,)`` where in the step it is least, as a fraction ``(s + tau*) / S`` of the step.
    """
    d = agents - robot[:, None, :]  # (S+1, n, 2)
    if len(d) == 1:
        return np.linalg.norm(d[0], axis=-1), np.zeros(d.shape[1])
    d0, D = d[:-1], np.diff(d, axis=0)  # (S, n, 2)
    DD = (D * D).sum(-1)
    tau = np.clip(-(d0 * D).sum(-1) / np.where(DD > 0, DD, 1.0), 0.0, 1.0)
    if jumps is not None and jumps.any():  # a jump's segment is not travelled: its nearer end stands for it
        tau = np.where(jumps, (np.linalg.norm(d[1:], axis=-1) < np.linalg.norm(d0, axis=-1)).astype(float), tau)
    dist = np.linalg.norm(d0 + tau[..., None] * D, axis=-1)  # (S, n)
    s = np.argmin(dist, axis=0)
    n = np.arange(d.shape[1])
    return dist[s, n], (s + tau[s, n]) / len(d0)


class AgentWorld:
    """One run's moving discs: scheduled movers and social-force walkers (the module docstring).

    Parameters
    ----------
    movers : sequence of Mover
        The scheduled movers.
    crowd : Crowd or None
        The pedestrians.
    dt : float
        The control step, seconds.
    workspace : (xmin, xmax, ymin, ymax)
        The box the random walkers cross.
    obstacle_centers, obstacle_radii : numpy.ndarray
        The static discs (the walkers keep away from them and never start inside one).
    robot_start : (x, y)
        Where the robot starts (random walkers start at least ``START_CLEARANCE`` beyond their radius from it).
    """

    def __init__(
        self,
        movers: Sequence[Mover],
        crowd: Crowd | None,
        dt: float,
        workspace: tuple[float, float, float, float],
        obstacle_centers: np.ndarray,
        obstacle_radii: np.ndarray,
        robot_start: Sequence[float],
    ):
        self.movers = tuple(movers)
        self.crowd = crowd if crowd is not None and crowd.size else None
        self.dt = float(dt)
        self.workspace = tuple(float(v) for v in workspace)
        self.centers = np.asarray(obstacle_centers, dtype=float).reshape(-1, 2)
        self.disc_radii = np.asarray(obstacle_radii, dtype=float).reshape(-1)
        self.robot_start = np.asarray(robot_start[:2], dtype=float)
        model = self.crowd.model if self.crowd is not None else SocialForce()
        self.model = model
        m = model
        self._prm = np.array([m.V0, m.sigma, m.step, m.U0, m.R, np.cos(np.radians(m.fov) / 2), m.c])
        self.substeps = max(1, int(round(self.dt / model.substep)))
        walker_radii = [] if self.crowd is None else [self.crowd.radius] * self.crowd.size
        self.radii = np.array([mv.radius for mv in self.movers] + walker_radii, dtype=float)
        self.scheduled = np.arange(len(self.radii)) < len(self.movers)
        self.reset(0)

    @property
    def n(self) -> int:
        """How many agents there are."""
        return len(self.radii)

    # ------------------------------------------------------------------ state
    def reset(self, seed: int) -> None:
        """Back to ``t = 0`` with the crowd of ``seed`` (its own stream, :data:`~mpc.agents.spec.CROWD_STREAM`)."""
        self.k = 0
        self.rng = np.random.default_rng([int(seed), CROWD_STREAM])
        c = self.crowd
        m = 0 if c is None else c.size
        self.p, self.v = np.zeros((m, 2)), np.zeros((m, 2))
        self.goal, self.origin = np.zeros((m, 2)), np.zeros((m, 2))
        self.v0 = np.zeros(m)
        self.parked = np.zeros(m, dtype=bool)
        self.respawned = np.zeros(m, dtype=bool)
        if c is None:
            return
        for j, w in enumerate(c.walkers):
            self.p[j], self.goal[j], self.origin[j], self.v0[j] = w.start, w.goal, w.start, w.speed
        for j in range(len(c.walkers), m):
            self._spawn(j, initial=True)
        e = self._directions()
        self.v = self.v0[:, None] * e

    def _spawn(self, j: int, initial: bool = False) -> None:
        """A random walker's new trip: from outside a random edge to outside the opposite one; at ``t = 0``
        somewhere along it, clear of the discs and of the robot's start."""
        c = self.crowd
        assert c is not None
        xmin, xmax, ymin, ymax = self.workspace
        mg = c.spawn_margin + c.radius
        for _ in range(1000):
            edge = self.rng.integers(4)
            a, b = self.rng.uniform(size=2)
            if edge < 2:  # left or right edge: walk across in x
                x0, x1 = (xmin - mg, xmax + mg) if edge == 0 else (xmax + mg, xmin - mg)
                start, goal = np.array([x0, ymin + a * (ymax - ymin)]), np.array([x1, ymin + b * (ymax - ymin)])
            else:
                y0, y1 = (ymin - mg, ymax + mg) if edge == 2 else (ymax + mg, ymin - mg)
                start, goal = np.array([xmin + a * (xmax - xmin), y0]), np.array([xmin + b * (xmax - xmin), y1])
            speed = self.rng.uniform(*c.speed)
            if initial:
                start = start + self.rng.uniform() * (goal - start)
            clear_discs = np.all(np.linalg.norm(start - self.centers, axis=1) > self.disc_radii + c.radius + 0.1)
            clear_robot = np.linalg.norm(start - self.robot_start) > c.radius + START_CLEARANCE
            if clear_discs and (clear_robot or not initial):
                break
        self.p[j], self.goal[j], self.origin[j], self.v0[j] = start, goal, start, speed
        self.parked[j] = False

    def _directions(self) -> np.ndarray:
        g = self.goal - self.p
        norm = np.linalg.norm(g, axis=1, keepdims=True)
        return g / np.where(norm > 1e-9, norm, 1.0)

    def snapshot(self) -> AgentSnapshot:
        """Every agent's position and velocity now (movers first): what a controller is told."""
        t = self.k * self.dt
        pm = np.array([mv.position(t, self.dt) for mv in self.movers]).reshape(-1, 2)
        vm = np.array([mv.velocity(t, self.dt) for mv in self.movers]).reshape(-1, 2)
        return AgentSnapshot(
            t=t,
            positions=np.vstack([pm, self.p]),
            velocities=np.vstack([vm, self.v]),
            radii=self.radii.copy(),
            scheduled=self.scheduled.copy(),
            movers=self.movers,
            dt=self.dt,
        )

    # ------------------------------------------------------------------ motion
    def advance(self, robot_from: Sequence[float] | np.ndarray, robot_to: Sequence[float] | np.ndarray) -> StepMotion:
        """Move the world from ``t_k`` to ``t_{k+1}`` with the robot on the straight segment between its positions.

        Parameters
        ----------
        robot_from, robot_to : (x, y)
            The robot's positions at ``t_k`` and ``t_{k+1}``.

        Returns
        -------
        StepMotion
            The step's substeps: times, every agent's centre and the robot's position.
        """
        S, h = self.substeps, self.dt / self.substeps
        r0, r1 = np.asarray(robot_from[:2], dtype=float), np.asarray(robot_to[:2], dtype=float)
        frac = np.arange(S + 1) / S
        robot = r0 + frac[:, None] * (r1 - r0)
        robot_v = (r1 - r0) / self.dt
        times = self.k * self.dt + frac * self.dt
        walkers = np.empty((S + 1, len(self.p), 2))
        walkers[0] = self.p
        v_start = self.v.copy()
        jumps = np.zeros((S, self.n), dtype=bool)
        first = len(self.movers)
        for s in range(S):  # a handful of substeps a step; each is vectorised over the walkers
            self._substep(h, robot[s], robot_v)
            walkers[s + 1] = self.p
            jumps[s, first:] = self.respawned
        movers = np.stack([mv.position(times, self.dt) for mv in self.movers], axis=1) if self.movers else None
        agents = walkers if movers is None else np.concatenate([movers, walkers], axis=1)
        velocities = np.stack([v_start, self.v])
        if self.movers:
            ends = times[[0, -1]]
            mv_v = np.stack([mv.velocity(ends, self.dt) for mv in self.movers], axis=1)  # (2, movers, 2)
            velocities = np.concatenate([mv_v, velocities], axis=1)
        self.k += 1
        return StepMotion(times, agents, robot, self.radii, velocities, jumps)

    def _substep(self, h: float, robot: np.ndarray, robot_v: np.ndarray) -> None:
        """One semi-implicit Euler substep of the walkers (:class:`~mpc.agents.spec.SocialForce`)."""
        if not len(self.p):
            self.respawned = np.zeros(0, dtype=bool)
            return
        c, m = self.crowd, self.model
        assert c is not None
        e = self._directions()
        acc = (self.v0[:, None] * e - self.v) / m.tau
        # the others: walkers, the movers (as walkers moving at their velocity) and, if reactive, the robot
        t = self.k * self.dt
        others_p, others_v, others_r = [self.p], [self.v], [np.full(len(self.p), c.radius)]
        if self.movers:
            others_p.append(np.array([mv.position(t, self.dt) for mv in self.movers]))
            others_v.append(np.array([mv.velocity(t, self.dt) for mv in self.movers]))
            others_r.append(self.radii[: len(self.movers)])
        if c.reactive:  # the robot is a point
            others_p.append(robot[None])
            others_v.append(robot_v[None])
            others_r.append(np.zeros(1))
        P, V, reach = np.vstack(others_p), np.vstack(others_v), c.radius + np.concatenate(others_r)
        forces(self.p, e, P, V, reach, self.centers, self.disc_radii, self._prm, acc)  # the functions below, compiled
        if m.fluctuation > 0:
            acc += m.fluctuation / np.sqrt(h) * self.rng.standard_normal(self.p.shape)
        v = self.v + h * acc
        speed = np.linalg.norm(v, axis=1, keepdims=True)
        cap = (m.max_speed * self.v0)[:, None]
        v = np.where(speed > cap, v * cap / np.where(speed > 0, speed, 1.0), v)
        v[self.parked] = 0.0
        self.v = v
        self.p = self.p + h * v
        self._arrivals()

    def _arrivals(self) -> None:
        c = self.crowd
        assert c is not None
        arrived = (np.linalg.norm(self.goal - self.p, axis=1) < ARRIVAL_RADIUS) & ~self.parked
        #: the walkers that respawned in the last substep
        self.respawned = arrived & c.respawn
        for j in np.flatnonzero(arrived):
            if not c.respawn:
                self.parked[j] = True
                self.v[j] = 0.0
            elif j < len(c.walkers):
                self.p[j] = self.origin[j]
                self.v[j] = self.v0[j] * self._directions()[j]
            else:
                self._spawn(int(j))
                self.v[j] = self.v0[j] * self._directions()[j]


def social_repulsion(
    p: np.ndarray, P: np.ndarray, V: np.ndarray, reach: np.ndarray, m: SocialForce, exclude_self: bool
) -> np.ndarray:
    """The walkers' repulsion ``-grad V(b)`` from each agent at ``P`` moving at ``V``: ``(len(p), len(P), 2)``.

    ``r = p_a - P_b``, ``s = ||V_b|| step``, ``r' = r - s e_b``, ``2 b = sqrt((||r|| + ||r'||)^2 - s^2)``,
    ``V(b) = V0 exp(-(b - reach_b) / sigma)`` with ``reach_b`` the two bodies' radii summed (the robot's is 0:
    it is a point), so the force is the classical one at the bodies' edges, and
    ``-grad_r V = (V(b) / sigma) (||r|| + ||r'||) (r/||r|| + r'/||r'||) / (4 b)``.  With ``exclude_self`` the
    first ``len(p)`` rows of ``P`` are the walkers themselves (no force on oneself).
    """
    r = p[:, None, :] - P[None, :, :]  # (a, b, 2)
    speed = np.linalg.norm(V, axis=1)
    e_b = V / np.where(speed > 1e-9, speed, 1.0)[:, None]
    s = (speed * m.step)[None, :, None]
    r2 = r - s * e_b[None]
    nr = np.maximum(np.linalg.norm(r, axis=-1), 1e-6)
    nr2 = np.maximum(np.linalg.norm(r2, axis=-1), 1e-6)
    sum_n = nr + nr2
    b = 0.5 * np.sqrt(np.maximum(sum_n**2 - s[..., 0] ** 2, 1e-12))
    b = np.maximum(b, 1e-3)
    mag = (m.V0 / m.sigma) * np.exp(-(b - reach[None, :]) / m.sigma) * sum_n / (4.0 * b)
    f = mag[..., None] * (r / nr[..., None] + r2 / nr2[..., None])
    if exclude_self:
        idx = np.arange(len(p))
        f[idx, idx] = 0.0
    return f


def disc_repulsion(p: np.ndarray, centers: np.ndarray, radii: np.ndarray, m: SocialForce) -> np.ndarray:
    """Each static disc's repulsion ``(U0 / R) exp(-d / R)`` away from its centre (``d``: the distance to its edge):
    ``(len(p), n_discs, 2)``."""
    if not len(centers):
        return np.zeros((len(p), 0, 2))
    r = p[:, None, :] - centers[None]
    n = np.maximum(np.linalg.norm(r, axis=-1), 1e-6)
    d = n - radii[None]
    mag = (m.U0 / m.R) * np.exp(-np.maximum(d, 0.0) / m.R)
    return mag[..., None] * r / n[..., None]


def fov_weight(e: np.ndarray, f: np.ndarray, m: SocialForce) -> np.ndarray:
    """Per pair ``(a, b, 1)``: 1 where the force ``f[a, b]`` comes from within half the field of view of walker
    ``a``'s direction ``e[a]`` (its source, along ``-f``, in front), else ``c``."""
    norm = np.linalg.norm(f, axis=-1)
    in_view = (e[:, None, :] * -f).sum(axis=-1) >= norm * np.cos(np.radians(m.fov) / 2)
    return np.where(in_view, 1.0, m.c)[..., None]
