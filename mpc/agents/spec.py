"""Moving discs as data: scheduled movers, pedestrians and the social-force model's constants.

Every class here is frozen and validated when it is built, like the rest of a :class:`~mpc.scenario.Scenario`:
a bad value raises :class:`~mpc.errors.ScenarioError` naming its key (``agents[2].speed``, ``crowd.radius``) and
the fix.  What a run does with them is :mod:`mpc.agents.world`.

Scheduled movers
----------------
A :class:`Mover` is a disc whose whole future is part of the scenario, so every controller may know it:

- ``kind = "path"``: it moves along the polyline ``points`` at ``speed`` (m/s), starting ``phase`` metres along
  it, and at the end of the polyline it goes round again (``mode = "loop"``: the polyline closed by its last
  segment back to the first point), turns back (``"bounce"``) or stays (``"stop"``);
- ``kind = "steps"``: ``points`` is its position at each control step ``k = 0, 1, ...`` (linear in between, held
  after the last).

Pedestrians
-----------
A :class:`Crowd` is ``count`` social-force walkers (:class:`SocialForce`) that cross the workspace between random
points outside its edges and respawn there when they arrive, plus any ``walkers`` given one by one
(:class:`Walker`: a start, a goal and a speed, e.g. one coming down the path).  ``reactive`` walkers also keep
away from the robot; blind ones do not.  Their randomness (where they spawn, how fast they want to walk, the
model's fluctuation) comes from the run's seed on a stream of its own (:data:`CROWD_STREAM`), so every controller
meets the same crowd from the same seed.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields
from typing import Any

import numpy as np

from ..errors import ScenarioError
from ..validate import check_keys, table, vector

#: the entropy words a run's crowd draws from beside its seed: ``default_rng([seed, CROWD_STREAM])``, independent
#: of the motion noise's ``default_rng(seed)``
CROWD_STREAM = 0x70ED
MOVER_KINDS = ("path", "steps")
MOVER_MODES = ("loop", "bounce", "stop")
#: the keys only a ``kind = "path"`` mover reads
PATH_ONLY = ("speed", "mode", "phase")
#: the speeds (m/s) a walker may be given: from a slow stroll to a brisk walk
WALKING_SPEEDS = (0.1, 2.5)


def _number(key: str, value: Any, *, low: float | None = None, high: float | None = None, open_low=False) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise ScenarioError(key, f"must be a number, got {type(value).__name__} {value!r}")
    v = float(value)
    if not math.isfinite(v):
        raise ScenarioError(key, f"must be finite, got {v}")
    if low is not None and (v < low or (open_low and v == low)):
        raise ScenarioError(key, f"must be {'>' if open_low else '>='} {low:g}, got {v:g}")
    if high is not None and v > high:
        raise ScenarioError(key, f"must be <= {high:g}, got {v:g}")
    return v


def _xy(key: str, value: Any) -> tuple[float, float]:
    x, y = vector(key, value, 2)
    return x, y


def _points(key: str, value: Any, minimum: int) -> tuple[tuple[float, float], ...]:
    if not isinstance(value, (list, tuple)) or len(value) < minimum:
        raise ScenarioError(key, f"must be a list of at least {minimum} points [[x, y], ...], got {value!r}")
    return tuple(_xy(f"{key}[{i}]", p) for i, p in enumerate(value))


def _speed(key: str, value: Any) -> float:
    lo, hi = WALKING_SPEEDS
    v = _number(key, value)
    if not lo <= v <= hi:
        raise ScenarioError(key, f"{v:g} m/s is no walking speed; give one in [{lo:g}, {hi:g}] m/s")
    return v


@dataclass(frozen=True)
class Mover:
    """A scheduled mover: a disc whose whole motion is given (the module docstring).

    Parameters
    ----------
    radius : float
        Metres, ``> 0``.
    points : sequence of (x, y)
        ``kind = "path"``: the polyline's vertices (at least two); ``"steps"``: the position at each control step.
    kind : {"path", "steps"}
        How ``points`` are read.
    speed : float
        ``"path"``: metres per second along the polyline, ``> 0``.
    mode : {"loop", "bounce", "stop"}
        ``"path"``: what it does at the polyline's end.
    phase : float
        ``"path"``: where it is at ``t = 0``, metres along the polyline (``>= 0``).
    """

    radius: float
    points: tuple[tuple[float, float], ...]
    kind: str = "path"
    speed: float = 0.5
    mode: str = "loop"
    phase: float = 0.0
    where: str = field(default="agents[0]", repr=False, compare=False)
    """The key prefix errors name (set by the scenario reader)."""

    def __post_init__(self):
        w = self.where
        if self.kind not in MOVER_KINDS:
            raise ScenarioError(f"{w}.kind", f"unknown kind {self.kind!r}; use one of {', '.join(MOVER_KINDS)}")
        object.__setattr__(self, "radius", _number(f"{w}.radius", self.radius, low=0.0, open_low=True))
        object.__setattr__(self, "points", _points(f"{w}.points", self.points, 2 if self.kind == "path" else 1))
        if self.kind == "path":
            if self.mode not in MOVER_MODES:
                raise ScenarioError(f"{w}.mode", f"unknown mode {self.mode!r}; use one of {', '.join(MOVER_MODES)}")
            object.__setattr__(self, "speed", _number(f"{w}.speed", self.speed, low=0.0, open_low=True))
            object.__setattr__(self, "phase", _number(f"{w}.phase", self.phase, low=0.0))
            if self.length <= 0:
                raise ScenarioError(f"{w}.points", "the path has zero length; give points that are apart")

    @property
    def length(self) -> float:
        """The polyline's length (metres; with ``mode = "loop"`` including the closing segment)."""
        return float(np.sum(np.linalg.norm(np.diff(self._vertices(), axis=0), axis=1)))

    def _vertices(self) -> np.ndarray:
        P = np.asarray(self.points, dtype=float)
        return np.vstack([P, P[:1]]) if self.kind == "path" and self.mode == "loop" else P

    def position(self, t: Any, dt: float) -> np.ndarray:
        """Its centre at times ``t`` (seconds from the run's start, any shape): ``t.shape + (2,)``.

        Parameters
        ----------
        t : array_like
            Times, seconds.
        dt : float
            The scenario's time step (``kind = "steps"`` reads ``points[k]`` at ``t = k dt``).

        Returns
        -------
        numpy.ndarray
            The positions.
        """
        t = np.asarray(t, dtype=float)
        V = self._vertices()
        if self.kind == "steps":
            s = np.clip(t / dt, 0.0, len(V) - 1.0)
            i = np.minimum(np.floor(s).astype(int), len(V) - 2) if len(V) > 1 else np.zeros_like(s, dtype=int)
            if len(V) == 1:
                return np.broadcast_to(V[0], t.shape + (2,)).copy()
            f = (s - i)[..., None]
            return (1 - f) * V[i] + f * V[i + 1]
        seg = np.linalg.norm(np.diff(V, axis=0), axis=1)
        cum = np.concatenate([[0.0], np.cumsum(seg)])
        L = cum[-1]
        d = self.phase + self.speed * np.maximum(t, 0.0)
        if self.mode == "loop":
            d = np.mod(d, L)
        elif self.mode == "bounce":
            d = np.mod(d, 2 * L)
            d = np.where(d > L, 2 * L - d, d)
        else:
            d = np.minimum(d, L)
        i = np.clip(np.searchsorted(cum, d, side="right") - 1, 0, len(seg) - 1)
        f = ((d - cum[i]) / np.where(seg[i] > 0, seg[i], 1.0))[..., None]
        return (1 - f) * V[i] + f * V[i + 1]

    def velocity(self, t: Any, dt: float, h: float = 1e-3) -> np.ndarray:
        """Its velocity at times ``t`` (a central difference over ``h`` seconds): ``t.shape + (2,)``."""
        t = np.asarray(t, dtype=float)
        return (self.position(t + h, dt) - self.position(np.maximum(t - h, 0.0), dt)) / (t + h - np.maximum(t - h, 0))


@dataclass(frozen=True)
class Walker:
    """One pedestrian given by hand: it walks from ``start`` to ``goal`` at ``speed`` (m/s).

    With ``respawn`` (the crowd's) it starts again from ``start`` once it has arrived; otherwise it stays at the
    goal (walking on the spot: its velocity is zero).
    """

    start: tuple[float, float]
    goal: tuple[float, float]
    speed: float = 1.0
    where: str = field(default="crowd.walkers[0]", repr=False, compare=False)

    def __post_init__(self):
        w = self.where
        object.__setattr__(self, "start", _xy(f"{w}.start", self.start))
        object.__setattr__(self, "goal", _xy(f"{w}.goal", self.goal))
        object.__setattr__(self, "speed", _speed(f"{w}.speed", self.speed))
        if math.dist(self.start, self.goal) < 1e-6:
            raise ScenarioError(f"{w}.goal", "is the walker's start; give a goal apart from it")


@dataclass(frozen=True)
class SocialForce:
    """The social-force model's constants (Helbing & Molnar 1995, with the usual field-of-view weight).

    A walker ``a`` at ``p_a`` with velocity ``v_a``, wanting to walk at ``v0_a`` towards its goal (direction
    ``e_a``), accelerates by

        dv_a/dt = (v0_a e_a - v_a) / tau
                  + sum_b  w(e_a, -grad) * (-grad_{r_ab} V(b_ab))            the other walkers (and the robot)
                  + sum_i  w(e_a, -grad) * (-grad_{r_ai} U(||r_ai|| - R_i))   the discs
                  + fluctuation * xi,   xi ~ N(0, I)

    with ``V(b) = V0 exp(-(b - R_ab) / sigma)`` (``R_ab``: the two bodies' radii summed, the robot a point) over
    the ellipse's semi-minor axis
    ``2 b = sqrt((||r|| + ||r - v_b step e_b||)^2 - (v_b step)^2)`` (``r = p_a - p_b``; it stretches along the
    other's motion), ``U(d) = U0 exp(-d / R)`` of the distance to a disc's edge, and the field-of-view weight
    ``w = 1`` where the force comes from within ``fov / 2`` of the walker's direction, else ``c``.  Speeds are
    capped at ``max_speed`` times the walker's own ``v0``.  Integrated by semi-implicit Euler over ``substep``.
    """

    tau: float = 0.5
    """Relaxation time towards the desired velocity, seconds."""
    V0: float = 2.1
    """Strength of the walkers' mutual repulsion, m^2/s^2."""
    sigma: float = 0.3
    """Range of the walkers' mutual repulsion, metres."""
    step: float = 0.5
    """Look-ahead of the other's motion in the ellipse (``s = v step``), seconds."""
    U0: float = 10.0
    """Strength of a disc's repulsion, m^2/s^2."""
    R: float = 0.2
    """Range of a disc's repulsion, metres."""
    fov: float = 200.0
    """Field of view, degrees."""
    c: float = 0.5
    """Weight of a force from outside the field of view."""
    max_speed: float = 1.3
    """A walker's speed cap, as a multiple of its desired speed."""
    fluctuation: float = 0.1
    """Standard deviation of the random acceleration, m/s^2 (per second of walking)."""
    substep: float = 0.1
    """Integration step, seconds (a control step is cut into whole substeps)."""

    def __post_init__(self):
        for f in fields(self):
            low = 0.0
            open_low = f.name not in ("fluctuation", "c")
            v = _number(f"crowd.model.{f.name}", getattr(self, f.name), low=low, open_low=open_low)
            object.__setattr__(self, f.name, v)
        if self.fov > 360:
            raise ScenarioError("crowd.model.fov", f"must be <= 360 degrees, got {self.fov:g}")
        if self.c > 1:
            raise ScenarioError("crowd.model.c", f"must be <= 1, got {self.c:g}")


@dataclass(frozen=True)
class Crowd:
    """Social-force pedestrians: ``count`` that cross the workspace at random plus ``walkers`` given by hand.

    Parameters
    ----------
    count : int
        Random walkers (``>= 0``): each spawns ``spawn_margin`` metres outside a random edge of the workspace,
        walks to a random point outside the opposite edge and spawns again.
    radius : float
        Every walker's radius, metres, ``> 0``.
    speed : (float, float)
        The range of desired speeds (m/s) the random walkers draw from, uniformly.
    reactive : bool
        Whether the walkers also keep away from the robot (it repels them like a walker does).
    walkers : sequence of Walker
        Walkers given one by one.
    respawn : bool
        Whether a walker that arrived starts again (a random one at a new random edge, a given one at its start).
    spawn_margin : float
        How far outside the workspace the random walkers spawn and aim, metres.
    model : SocialForce
        The model's constants.
    """

    count: int = 0
    radius: float = 0.3
    speed: tuple[float, float] = (0.8, 1.2)
    reactive: bool = True
    walkers: tuple[Walker, ...] = ()
    respawn: bool = True
    spawn_margin: float = 0.5
    model: SocialForce = field(default_factory=SocialForce)

    def __post_init__(self):
        if isinstance(self.count, bool) or not isinstance(self.count, (int, np.integer)) or self.count < 0:
            raise ScenarioError("crowd.count", f"must be a whole number >= 0, got {self.count!r}")
        object.__setattr__(self, "count", int(self.count))
        object.__setattr__(self, "radius", _number("crowd.radius", self.radius, low=0.0, open_low=True))
        if not isinstance(self.speed, (list, tuple)) or len(self.speed) != 2:
            raise ScenarioError("crowd.speed", f"must be a range [low, high] in m/s, got {self.speed!r}")
        lo, hi = (_speed(f"crowd.speed[{i}]", s) for i, s in enumerate(self.speed))
        if lo > hi:
            raise ScenarioError("crowd.speed", f"low {lo:g} is above high {hi:g}; give [low, high]")
        object.__setattr__(self, "speed", (lo, hi))
        if not isinstance(self.reactive, bool):
            raise ScenarioError("crowd.reactive", f"must be true or false, got {self.reactive!r}")
        if not isinstance(self.respawn, bool):
            raise ScenarioError("crowd.respawn", f"must be true or false, got {self.respawn!r}")
        object.__setattr__(self, "walkers", tuple(self.walkers))
        object.__setattr__(self, "spawn_margin", _number("crowd.spawn_margin", self.spawn_margin, low=0.0))

    @property
    def size(self) -> int:
        """How many walkers there are at any time."""
        return self.count + len(self.walkers)


def movers_from(data: Any) -> tuple[Mover, ...]:
    """The scenario file's ``agents`` list as :class:`Mover` s (each a table with the class's fields)."""
    if not isinstance(data, (list, tuple)):
        raise ScenarioError("agents", "must be a list of [[agents]] tables (kind, radius, points, ...), or []")
    names = [f.name for f in fields(Mover) if f.name != "where"]
    built = []
    for i, item in enumerate(data):
        where = f"agents[{i}]"
        given = table(where, item)
        check_keys(f"{where}.", given, names)
        for key in ("radius", "points"):
            if key not in given:
                raise ScenarioError(f"{where}.{key}", "is missing")
        if given.get("kind", "path") == "steps":
            for key in PATH_ONLY:
                if key in given:
                    raise ScenarioError(
                        f"{where}.{key}", 'has no effect with kind = "steps" (points are per step); drop it'
                    )
        built.append(Mover(**given, where=where))
    return tuple(built)


def crowd_from(data: Any) -> Crowd:
    """The scenario file's ``[crowd]`` table as a :class:`Crowd` (``[crowd.model]``: :class:`SocialForce`'s
    fields; ``[[crowd.walkers]]``: :class:`Walker` s)."""
    given = dict(table("crowd", data))
    check_keys("crowd.", given, [f.name for f in fields(Crowd)])
    if "model" in given:
        model = table("crowd.model", given["model"])
        check_keys("crowd.model.", model, [f.name for f in fields(SocialForce)])
        given["model"] = SocialForce(**model)
    if "walkers" in given:
        listed = given["walkers"]
        if not isinstance(listed, (list, tuple)):
            raise ScenarioError("crowd.walkers", "must be a list of [[crowd.walkers]] tables (start, goal, speed)")
        walkers = []
        for i, item in enumerate(listed):
            where = f"crowd.walkers[{i}]"
            w = table(where, item)
            check_keys(f"{where}.", w, ["start", "goal", "speed"])
            for key in ("start", "goal"):
                if key not in w:
                    raise ScenarioError(f"{where}.{key}", "is missing")
            walkers.append(Walker(**w, where=where))
        given["walkers"] = tuple(walkers)
    return Crowd(**given)
