"""Procedural scenario families: layouts no controller was tuned on.

Each family is a documented generator ``family(instance) -> Scenario``,
deterministic in ``instance``: its random numbers come from
``numpy.random.default_rng([crc32(family name), instance])``, so the same
(family, instance) is the same scenario on every machine and process.  A draw
that breaks a rule of :mod:`mpc.suite.checks` is redrawn from the same stream
(so redraws are deterministic too).

Three families put moving discs among the static ones (:mod:`mpc.agents`; left out of ``all``, so the static
leaderboard stays what it was: run them by name): ``crowd`` (social-force pedestrians in the problem's own layout,
instance ``i``: ``(4, 8, 12)[i mod 3]`` of them, reactive for ``(i div 3)`` even, blind for odd: instances
0-2 reactive 4 / 8 / 12, 3-5 blind 4 / 8 / 12, then again), ``patrol`` (scheduled movers crossing a random loop)
and ``head-on`` (a walker coming down a straight path, reactive on even instances, blind on odd).

Every family but ``warehouse`` keeps the problem's limits (``[-3, 3]^2``,
``0 <= v <= 1``, ``|w| <= 1``), time step, cost and safety margin (0.15 m, so the
narrowest passage allowed is 0.6 m); they differ in reference, obstacles, start
and noise.  ``warehouse`` is the scale case: a 100 m x 100 m floor, 50 discs and a
2,000-step tour (:func:`warehouse_layout`); it keeps the controls, time step, cost,
margin and noise, and is left out of ``all`` (run it by name).

Periodic references are Lissajous curves ``c + (A sin(a t + phi_x), B sin(b t + phi_y))``
with ``a = 2 pi n_x / (P dt)``, ``b = 2 pi n_y / (P dt)`` (``P`` steps a lap):
a circle (``n = (1, 1)``, ``A = B``), an ellipse (``A != B``), a figure-eight
(``(1, 2)``) or the problem's curve (``(1, 3)``).  A phase shift ``phi`` along
the curve (``phi_x + n_x phi``, ``phi_y + n_y phi``) moves the start without
changing the shape, and negating both frequencies reverses the direction.
The start of a loop family is the reference's first point, facing along it.
"""

from __future__ import annotations

import difflib
import math
import zlib
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from mpc.agents.spec import Crowd, Mover, Walker
from mpc.errors import MpcTrackError
from mpc.geometry import box_distance, wrap_angle
from mpc.scenario import LissajousReference, Obstacle, Scenario, ScenarioError, WaypointReference

from .checks import violations


class SuiteError(MpcTrackError, ValueError):
    """A suite request that cannot be met (an unknown family, a generator that finds no valid draw)."""


class UnknownFamilyError(SuiteError):
    pass


MAX_DRAWS = 200  # redraws before a generator gives up (none has needed more than a few dozen)
LOOP_STEPS = 160  # run length of the generated loop families (more than one lap)
_DEFAULT = Scenario.default()
_BOX = _DEFAULT.limits.workspace


# ----------------------------------------------------------------------------- drawing helpers
def rng_for(family: str, instance: int) -> np.random.Generator:
    """The family's random stream for ``instance`` (``crc32`` of the name: stable across processes)."""
    return np.random.default_rng([zlib.crc32(family.encode()), int(instance)])


def lissajous(
    n: tuple[int, int],
    amplitude: tuple[float, float],
    center: tuple[float, float],
    period: int,
    shift: float = 0.0,
    reverse: bool = False,
    phase: tuple[float, float] = (math.pi / 2, 0.0),
    dt: float = _DEFAULT.dt,
) -> LissajousReference:
    """A closed Lissajous curve with ``n`` laps per axis per ``period`` steps, started ``shift`` along it."""
    base = 2 * math.pi / (period * dt) * (-1.0 if reverse else 1.0)
    return LissajousReference(
        amplitude=amplitude,
        frequency=(base * n[0], base * n[1]),
        phase=(phase[0] + n[0] * shift, phase[1] + n[1] * shift),
        center=center,
        period_steps=period,
    )


def random_loop(
    rng: np.random.Generator, period: int, shapes=("circle", "ellipse", "eight", "lissajous")
) -> LissajousReference:
    """A circle, an ellipse, a figure-eight or a (1, 3) Lissajous curve inside the box (1 m or more from it)."""
    shape = shapes[rng.integers(len(shapes))]
    if shape == "circle":
        a = rng.uniform(1.2, 2.0)
        amp, n = (a, a), (1, 1)
    elif shape == "ellipse":
        amp, n = (rng.uniform(1.3, 2.0), rng.uniform(0.9, 1.6)), (1, 1)
        amp = amp if rng.random() < 0.5 else amp[::-1]
    elif shape == "eight":
        amp, n = (rng.uniform(1.6, 2.0), rng.uniform(1.2, 2.0)), (1, 2)
    else:
        amp, n = (rng.uniform(1.6, 2.0), rng.uniform(1.6, 2.0)), (1, 3)
    room = [max(0.0, 2.0 - a) for a in amp]  # keeps |c| + A <= 2: 1 m from the box
    center = (rng.uniform(-room[0], room[0]), rng.uniform(-room[1], room[1]))
    return lissajous(n, amp, center, period, shift=rng.uniform(0, 2 * math.pi), reverse=bool(rng.random() < 0.5))


def start_on(reference, dt: float = _DEFAULT.dt) -> tuple[float, float, float]:
    """The reference's first point, facing along it."""
    return tuple(float(v) for v in reference.sample(0, dt))  # type: ignore[return-value]


def path_normal(scenario: Scenario, k: int) -> tuple[np.ndarray, np.ndarray]:
    """The reference point at step ``k`` and the unit normal (left of the heading) there."""
    r = scenario.reference_at(k)
    return r[:2], np.array([-math.sin(r[2]), math.cos(r[2])])


def add_discs(
    rng: np.random.Generator,
    scenario: Scenario,
    count: int,
    draw: Callable[[], tuple[np.ndarray, float]],
    tries: int = 60,
) -> Scenario:
    """Add up to ``count`` discs from ``draw()``, each redrawn until the scenario stays valid."""
    for _ in range(count):
        for _ in range(tries):
            c, r = draw()
            try:
                disc = Obstacle((float(c[0]), float(c[1])), float(r))
                cand = scenario.replace(obstacles=(*scenario.obstacles, disc))
            except ScenarioError:  # the start inside the new disc
                continue
            if not violations(cand):
                scenario = cand
                break
    return scenario


def on_path_disc(
    rng: np.random.Generator,
    scenario: Scenario,
    period: int,
    radius: tuple[float, float],
    offset: float = 0.0,
    skip: int = 12,
) -> Callable[[], tuple[np.ndarray, float]]:
    """A drawer of discs centred on a random reference point (``skip`` steps clear of the start), moved
    ``offset`` (at most) along the normal."""

    def draw():
        p, n = path_normal(scenario, int(rng.integers(skip, period - 4)))
        return p + n * rng.uniform(-offset, offset), rng.uniform(*radius)

    return draw


# ----------------------------------------------------------------------------- the families
@dataclass(frozen=True)
class Family:
    """A scenario generator and its description (``mpc-track suite --list`` prints both)."""

    name: str
    summary: str
    parameters: str
    draw: Callable[[np.random.Generator, int], Scenario | None]  # one attempt (None: draw again)
    layout_fixed: bool = False  # the problem's own layout, taken as it is (not held to the passage rule)
    in_all: bool = True  # one of the families ``all`` selects (the scale case is run by name)

    def __call__(self, instance: int) -> Scenario:
        """The scenario of ``instance`` (an integer >= 0), valid by :mod:`mpc.suite.checks`."""
        if isinstance(instance, bool) or not isinstance(instance, (int, np.integer)) or instance < 0:
            raise SuiteError(f"instance: must be an integer >= 0, got {instance!r}")
        rng = rng_for(self.name, int(instance))
        for _ in range(MAX_DRAWS):
            try:
                sc = self.draw(rng, int(instance))
            except ScenarioError:  # e.g. the start inside a disc: draw again
                continue
            if sc is not None and (self.layout_fixed or not violations(sc)):
                return sc.replace(name=f"{self.name}-{int(instance)}")
        raise SuiteError(f"family {self.name}: no valid scenario for instance {instance} in {MAX_DRAWS} draws")


def _default(rng, instance):
    return _DEFAULT


def _on_path(rng, instance):
    period = int(rng.integers(100, 131))
    ref = random_loop(rng, period)
    sc = _DEFAULT.replace(reference=ref, start=start_on(ref), obstacles=(), steps=LOOP_STEPS)
    n = int(rng.integers(1, 4))
    sc = add_discs(rng, sc, n, on_path_disc(rng, sc, period, (0.25, 0.5)))
    return sc if len(sc.obstacles) == n else None


def _field(rng, instance):
    period = int(rng.integers(100, 131))
    ref = random_loop(rng, period)
    sc = _DEFAULT.replace(reference=ref, start=start_on(ref), obstacles=(), steps=LOOP_STEPS)
    n = int(rng.integers(4, 9))
    on = on_path_disc(rng, sc, period, (0.2, 0.45))
    near = on_path_disc(rng, sc, period, (0.2, 0.45), offset=1.0)
    sc = add_discs(rng, sc, n, lambda: on() if rng.random() < 0.35 else near())
    return sc if len(sc.obstacles) == n else None


def _gate(rng, instance):
    period = int(rng.integers(100, 131))
    ref = random_loop(rng, period)
    sc = _DEFAULT.replace(reference=ref, start=start_on(ref), obstacles=(), steps=LOOP_STEPS)
    k = int(rng.integers(20, period - 10))
    p, n = path_normal(sc, k)
    gap, radius = rng.uniform(0.6, 1.0), rng.uniform(0.3, 0.45)
    mid = p + n * rng.uniform(-0.3, 0.3) * gap  # the path passes through the gap, off its middle
    offset = n * (gap / 2 + radius)
    pair = (Obstacle(tuple(mid + offset), radius), Obstacle(tuple(mid - offset), radius))
    sc = sc.replace(obstacles=pair)
    if violations(sc):
        return None
    far = lambda: on_path_disc(rng, sc, period, (0.25, 0.45), offset=0.8, skip=12)()  # noqa: E731
    sc = add_discs(rng, sc, 1, far)
    return sc if len(sc.obstacles) == 3 else None


def _crossing(rng, instance):
    period = int(rng.integers(100, 131))
    amp = (rng.uniform(1.8, 2.2), rng.uniform(1.2, 1.9))
    center = (rng.uniform(-0.4, 0.4), rng.uniform(-0.4, 0.4))
    # phase (0, 0): the crossing is at the centre at t = 0; the shift starts the robot on a lobe
    shift = rng.uniform(math.pi / 3, 2 * math.pi / 3) + math.pi * int(rng.integers(2))
    ref = lissajous((1, 2), amp, center, period, shift=shift, reverse=bool(rng.random() < 0.5), phase=(0.0, 0.0))
    crossing = Obstacle(tuple(np.asarray(center) + rng.uniform(-0.1, 0.1, 2)), rng.uniform(0.25, 0.45))
    sc = _DEFAULT.replace(reference=ref, start=start_on(ref), obstacles=(crossing,), steps=LOOP_STEPS)
    if violations(sc):
        return None
    if rng.random() < 0.5:  # sometimes one more disc on a lobe
        sc = add_discs(rng, sc, 1, on_path_disc(rng, sc, period, (0.2, 0.35)))
    return sc


# -- waypoints ------------------------------------------------------------------
WAYPOINT_SHAPES = ("L turn", "zigzag", "spline")
_INSET = 0.5  # the path keeps this far from the box


def resample(polyline: np.ndarray, spacing: float) -> np.ndarray:
    """Points every ``spacing`` metres along a polyline (the first vertex first)."""
    seg = np.linalg.norm(np.diff(polyline, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    t = np.arange(0.0, s[-1] + 1e-9, spacing)
    return np.column_stack([np.interp(t, s, polyline[:, 0]), np.interp(t, s, polyline[:, 1])])


def _fit_in_box(rng, shape: np.ndarray) -> np.ndarray | None:
    """``shape`` translated to a random place inside the box (inset), or None if it does not fit."""
    lo, hi = shape.min(axis=0), shape.max(axis=0)
    xmin, xmax, ymin, ymax = _BOX
    room_lo = np.array([xmin, ymin]) + _INSET - lo
    room_hi = np.array([xmax, ymax]) - _INSET - hi
    if np.any(room_hi < room_lo):
        return None
    return shape + rng.uniform(room_lo, room_hi)


def _polyline(rng, shape: str) -> np.ndarray | None:
    angle = rng.uniform(-math.pi, math.pi)
    if shape == "L turn":
        turn = math.pi / 2 * (1 if rng.random() < 0.5 else -1)
        legs = rng.uniform(2.5, 4.5, 2)
        d1 = np.array([math.cos(angle), math.sin(angle)])
        d2 = np.array([math.cos(angle + turn), math.sin(angle + turn)])
        pts = np.array([[0.0, 0.0], legs[0] * d1, legs[0] * d1 + legs[1] * d2])
    elif shape == "zigzag":
        zig = rng.uniform(math.radians(30), math.radians(60))
        legs = rng.uniform(1.0, 2.0, int(rng.integers(3, 7)))
        heads = angle + zig * np.where(np.arange(len(legs)) % 2 == 0, 1.0, -1.0)
        steps = legs[:, None] * np.column_stack([np.cos(heads), np.sin(heads)])
        pts = np.vstack([[0.0, 0.0], np.cumsum(steps, axis=0)])
    else:
        from scipy.interpolate import CubicSpline

        xmin, xmax, ymin, ymax = _BOX
        ctrl = rng.uniform([xmin + 1.0, ymin + 1.0], [xmax - 1.0, ymax - 1.0], (int(rng.integers(5, 8)), 2))
        if np.any(np.linalg.norm(np.diff(ctrl, axis=0), axis=1) < 1.2):
            return None
        chord = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(ctrl, axis=0), axis=1))])
        dense = CubicSpline(chord, ctrl, bc_type="natural")(np.linspace(0.0, chord[-1], 2000))
        return dense if np.all(np.abs(dense) <= 3.0 - _INSET) else None
    return _fit_in_box(rng, pts)


def straight_points(points: np.ndarray, spacing: float, clear: float = 1.0, window: float = 0.6) -> np.ndarray:
    """Indices of points where the path is straight (heading changes < 0.05 rad within ``window`` m either
    side) and at least ``clear`` m of path from both ends."""
    heading = np.arctan2(*np.diff(points, axis=0).T[::-1])
    turn = np.abs(wrap_angle(np.diff(heading)))  # at interior points 1..n-2
    w = max(1, int(math.ceil(window / spacing)))
    padded = np.concatenate([np.full(w, np.inf), turn, np.full(w, np.inf)])
    local = np.lib.stride_tricks.sliding_window_view(padded, 2 * w + 1).max(axis=1)  # points 1..n-2
    idx = np.arange(1, len(points) - 1)
    end = int(math.ceil(clear / spacing))
    return idx[(local < 0.05) & (idx >= end) & (idx <= len(points) - 1 - end)]


def _waypoints(rng, instance):
    shape = WAYPOINT_SHAPES[instance % len(WAYPOINT_SHAPES)]
    line = _polyline(rng, shape)
    if line is None:
        return None
    spacing = rng.uniform(0.15, 0.35)
    pts = resample(line, spacing)[:180]
    steps = int(np.clip(len(pts) + 20, 60, 200))  # the reference holds its last point for the rest
    if len(pts) < 10:
        return None
    ref = WaypointReference(points=tuple(map(tuple, pts)))
    sc = _DEFAULT.replace(reference=ref, start=start_on(ref), obstacles=(), steps=steps)
    straight = straight_points(pts, spacing)
    if len(straight) == 0:
        return None
    n = int(rng.integers(1, 3))

    def draw():
        i = int(rng.choice(straight))
        return pts[i], rng.uniform(0.25, 0.45)

    sc = add_discs(rng, sc, n, draw)
    return sc if sc.obstacles else None


# -- held ends --------------------------------------------------------------------
HELD_ENDS = ("wall", "disc", "mid-box")


def _leg_path(end: np.ndarray, heading: float, legs: np.ndarray, turns: np.ndarray) -> np.ndarray:
    """The polyline that ends at ``end`` with final ``heading``, built backwards: the last leg first, each
    earlier leg turned by ``-turns[i]`` from the one after it (legs ``(n,)``, turns ``(n - 1,)``)."""
    pts, h = [np.asarray(end, dtype=float)], heading
    for i, length in enumerate(legs[::-1]):
        pts.append(pts[-1] - length * np.array([math.cos(h), math.sin(h)]))
        if i < len(turns):
            h -= turns[::-1][i]
    return np.array(pts[::-1])


def _held(rng, instance):
    shape = HELD_ENDS[instance % len(HELD_ENDS)]
    xmin, xmax, ymin, ymax = _BOX
    m = _DEFAULT.safety_margin
    spacing, hold = rng.uniform(0.25, 0.35), int(rng.integers(25, 36))
    sign = 1.0 if rng.random() < 0.5 else -1.0
    if shape == "wall":  # an L whose second leg runs at a face of the box and stops 0.35-0.6 m from it
        face = int(rng.integers(4))
        heading = (0.0, math.pi / 2, math.pi, -math.pi / 2)[face] + rng.uniform(-0.3, 0.3)
        depth, along = rng.uniform(0.35, 0.6), rng.uniform(-1.5, 1.5)
        end = {0: (xmax - depth, along), 1: (along, ymax - depth), 2: (xmin + depth, along), 3: (along, ymin + depth)}
        line = _leg_path(np.array(end[face]), heading, rng.uniform(2.0, 3.5, 2), np.array([sign * math.pi / 2]))
    elif shape == "disc":  # an L that stops 0.05-0.25 m short of a disc's margin on its way
        heading = rng.uniform(-math.pi, math.pi)
        end = rng.uniform(-1.5, 1.5, 2)
        line = _leg_path(end, heading, rng.uniform(2.0, 3.5, 2), np.array([sign * math.pi / 2]))
    else:  # a U held in the middle of the box
        heading = rng.uniform(-math.pi, math.pi)
        end = rng.uniform(-1.0, 1.0, 2)
        legs = np.array([rng.uniform(1.5, 2.5), rng.uniform(1.2, 2.0), rng.uniform(1.5, 2.5)])
        line = _leg_path(end, heading, legs, np.array([sign * math.pi / 2, sign * math.pi / 2]))
    pts = resample(line, spacing)
    pts += line[-1] - pts[-1]  # the held point where it was drawn (the samples stop short of it by < spacing)
    if np.any(box_distance(pts, _BOX) < 0.3):
        return None
    ref = WaypointReference(points=tuple(map(tuple, pts)))
    r0 = ref.sample(0, _DEFAULT.dt)
    off = rng.uniform(0.2, 0.4) * (1.0 if rng.random() < 0.5 else -1.0)
    start = (
        float(r0[0] - off * math.sin(r0[2])),
        float(r0[1] + off * math.cos(r0[2])),
        float(wrap_angle(r0[2] + rng.uniform(-0.3, 0.3))),
    )
    sc = _DEFAULT.replace(reference=ref, start=start, obstacles=(), steps=max(len(pts) + hold, 60))
    if shape == "disc":
        radius = rng.uniform(0.3, 0.45)
        c = pts[-1] + (radius + m + rng.uniform(0.05, 0.25)) * np.array([math.cos(heading), math.sin(heading)])
        sc = add_discs(rng, sc, 1, lambda: (c, radius), tries=1)
        if not sc.obstacles:
            return None
    straight = straight_points(pts, spacing)
    straight = straight[straight < len(pts) - int(math.ceil(1.5 / spacing))]  # none near the held end
    if len(straight) and (shape != "disc" or rng.random() < 0.5):
        sc = add_discs(rng, sc, 1, lambda: (pts[int(rng.choice(straight))], rng.uniform(0.25, 0.4)))
    return sc


def _noise(rng, instance):
    factor = 2.0 if instance % 2 == 0 else 3.0
    return _DEFAULT.replace(noise={"std": tuple(factor * s for s in _DEFAULT.noise.std)})


def _fast(rng, instance):
    period = int(rng.integers(70, 81))
    ref = random_loop(rng, period, shapes=("eight", "lissajous"))
    r = ref.sample(np.arange(period + 1), _DEFAULT.dt)[:, :2]
    if np.linalg.norm(np.diff(r, axis=0), axis=1).max() / _DEFAULT.dt <= _DEFAULT.limits.v[1]:
        return None  # never faster than v_max: not this family
    sc = _DEFAULT.replace(reference=ref, start=start_on(ref), obstacles=(), steps=2 * period)
    return add_discs(rng, sc, int(rng.integers(1, 3)), on_path_disc(rng, sc, period, (0.25, 0.45), offset=0.5))


def _far_start(rng, instance):
    period = int(rng.integers(100, 131))
    ref = random_loop(rng, period)
    curve = ref.sample(np.arange(period), _DEFAULT.dt)[:, :2]
    xmin, xmax, ymin, ymax = _BOX
    m = _DEFAULT.safety_margin
    cand = rng.uniform([xmin + m, ymin + m], [xmax - m, ymax - m], (400, 2))
    off = np.linalg.norm(cand[:, None, :] - curve[None], axis=-1).min(axis=1)
    ok = np.nonzero((off >= 1.0) & (off <= 2.0))[0]
    if len(ok) == 0:
        return None
    p = cand[ok[0]]
    sc = _DEFAULT.replace(
        reference=ref,
        start=(float(p[0]), float(p[1]), float(rng.uniform(-math.pi, math.pi))),
        obstacles=(),
        steps=LOOP_STEPS,
    )
    return add_discs(rng, sc, int(rng.integers(1, 3)), on_path_disc(rng, sc, period, (0.25, 0.45), offset=0.5))


# -- the moving world: pedestrians and scheduled movers ----------------------------
CROWD_COUNTS = (4, 8, 12)
CROWD_STEPS = 120  # a lap and a fifth of the problem's reference (period 100)
MOVER_SPEEDS = (0.3, 0.7)  # m/s: slower than the robot's top speed, so it can always get out of the way
MOVER_CLEARANCE = 1.0  # a mover starts at least this beyond its radius from the robot's start (m)


def crowd_setting(instance: int) -> tuple[int, bool]:
    """``(pedestrians, reactive)`` of a ``crowd`` instance: ``(4, 8, 12)[i mod 3]``, reactive for ``i div 3`` even."""
    return CROWD_COUNTS[instance % len(CROWD_COUNTS)], (instance // len(CROWD_COUNTS)) % 2 == 0


def _crowd(rng, instance):
    count, reactive = crowd_setting(instance)
    return _DEFAULT.replace(steps=CROWD_STEPS, crowd=Crowd(count=count, reactive=reactive))


def _segment_gap(a: np.ndarray, b: np.ndarray, c: np.ndarray) -> float:
    """The distance from the point ``c`` to the segment ``ab``."""
    d = b - a
    t = float(np.clip((c - a) @ d / (d @ d), 0.0, 1.0))
    return float(np.linalg.norm(a + t * d - c))


def _crossing_segment(rng, scenario: Scenario, period: int, radius: float) -> tuple[np.ndarray, np.ndarray] | None:
    """A segment across the reference (about normal to it at a random point), inside the box and clear of the
    discs by ``radius`` + 0.2 m, or None."""
    p, n = path_normal(scenario, int(rng.integers(15, period - 5)))
    a = rng.uniform(-0.5, 0.5)
    d = np.array([n[0] * math.cos(a) - n[1] * math.sin(a), n[0] * math.sin(a) + n[1] * math.cos(a)])
    c, h = p + d * rng.uniform(-0.3, 0.3), rng.uniform(1.2, 2.0)
    ends = (c - h * d, c + h * d)
    inset = radius + 0.2
    xmin, xmax, ymin, ymax = _BOX
    if any(not (xmin + inset <= e[0] <= xmax - inset and ymin + inset <= e[1] <= ymax - inset) for e in ends):
        return None
    for o in scenario.obstacles:
        if _segment_gap(*ends, np.asarray(o.center)) < o.radius + inset:
            return None
    return ends


def _patrol_mover(rng, scenario: Scenario, period: int, kind: str) -> Mover | None:
    """One mover across the path: ``"periodic"`` (bouncing with the reference's period), ``"free"`` (bouncing or
    looping at any speed) or ``"steps"`` (crossing once, later, from one end to the other: its per-step list)."""
    radius = float(rng.uniform(0.25, 0.4))
    seg = _crossing_segment(rng, scenario, period, radius)
    if seg is None:
        return None
    a, b = seg
    L = float(np.linalg.norm(b - a))
    lap = period * scenario.dt
    if kind == "periodic":  # a bounce takes 2 L / v = lap / m, m whole
        ms = [m for m in range(1, 20) if MOVER_SPEEDS[0] <= 2 * L * m / lap <= MOVER_SPEEDS[1]]
        if not ms:
            return None
        speed = 2 * L * ms[int(rng.integers(len(ms)))] / lap
        mover = Mover(radius, (tuple(a), tuple(b)), speed=speed, mode="bounce", phase=float(rng.uniform(0, L)))
    elif kind == "free":
        mode = "bounce" if rng.random() < 0.5 else "loop"
        pts = (tuple(a), tuple(b)) if mode == "bounce" else (tuple(a), tuple(b), tuple(b + 0.4 * (b - a) / L))
        mover = Mover(radius, pts, speed=float(rng.uniform(*MOVER_SPEEDS)), mode=mode, phase=float(rng.uniform(0, L)))
    else:
        wait, speed = int(rng.integers(10, 80)), float(rng.uniform(*MOVER_SPEEDS))
        n = int(math.ceil(L / (speed * scenario.dt)))
        line = [tuple(a + (b - a) * min(1.0, j * speed * scenario.dt / L)) for j in range(n + 1)]
        mover = Mover(radius, tuple([tuple(a)] * wait + line), kind="steps")
    start = mover.position(0.0, scenario.dt)
    return mover if np.linalg.norm(start - np.asarray(scenario.start[:2])) >= radius + MOVER_CLEARANCE else None


def patrol_kind(instance: int) -> str:
    """The movers of a ``patrol`` instance: ``periodic`` (i mod 3 = 0), ``free`` (1), or a ``steps`` mover and
    free ones (2)."""
    return ("periodic", "free", "steps")[instance % 3]


def _patrol(rng, instance):
    period = int(rng.integers(100, 131))
    ref = random_loop(rng, period)
    sc = _DEFAULT.replace(reference=ref, start=start_on(ref), obstacles=(), steps=LOOP_STEPS)
    sc = add_discs(rng, sc, 1, on_path_disc(rng, sc, period, (0.25, 0.45), offset=1.0))
    kind = patrol_kind(instance)
    kinds = [kind] * int(rng.integers(1, 4)) if kind != "steps" else ["steps", *["free"] * int(rng.integers(0, 2))]
    movers = [_patrol_mover(rng, sc, period, k) for k in kinds]
    if any(m is None for m in movers):
        return None
    return sc.replace(agents=tuple(m for m in movers if m is not None))


def _head_on(rng, instance):
    angle, length = rng.uniform(-math.pi, math.pi), rng.uniform(4.0, 5.0)
    d = np.array([math.cos(angle), math.sin(angle)])
    c = rng.uniform(-0.5, 0.5, 2)
    line = np.array([c - 0.5 * length * d, c + 0.5 * length * d])
    if np.any(np.abs(line) > 3.0 - _INSET):
        return None
    pts = resample(line, rng.uniform(0.2, 0.3))
    ref = WaypointReference(points=tuple(map(tuple, pts)))
    sc = _DEFAULT.replace(reference=ref, start=start_on(ref), obstacles=(), steps=max(60, len(pts) + 30))
    n = np.array([-d[1], d[0]]) * (1 if rng.random() < 0.5 else -1)

    def beside():
        return c + d * rng.uniform(-0.5, 0.5) + n * rng.uniform(0.8, 1.1), rng.uniform(0.25, 0.4)

    sc = add_discs(rng, sc, 1, beside)
    side = n * rng.uniform(-0.15, 0.15)
    start, goal = line[1] + d * rng.uniform(1.0, 3.0) + side, line[0] - 1.5 * d + side
    walker = Walker(tuple(start), tuple(goal), speed=float(rng.uniform(0.8, 1.2)))
    return sc.replace(crowd=Crowd(walkers=(walker,), reactive=instance % 2 == 0, respawn=False))


# -- the warehouse: a floor at scale --------------------------------------------
WAREHOUSE_FLOOR = (0.0, 100.0, 0.0, 100.0)
WAREHOUSE_AISLES = (18.0, 34.0, 50.0, 66.0, 82.0)  # the aisles' centre lines (x, metres)
WAREHOUSE_STEPS = 2000
_AISLE_ENDS = (10.0, 90.0)  # the tour turns between aisles along y = 10 and y = 90
_SHELF_ENDS = (13.0, 87.0)  # a shelf row's corners (y), 3 m from where the tour turns
_TURN_RADIUS = 3.0


def fillet(points: np.ndarray, radius: float, spacing: float = 0.05) -> np.ndarray:
    """A polyline of straight legs with each corner replaced by the circular arc of ``radius`` tangent to both legs
    (the legs must be longer than the arcs take), sampled about every ``spacing`` metres."""
    out = [points[:1]]
    for a, b, c in zip(points[:-2], points[1:-1], points[2:], strict=True):
        u, w = (b - a) / np.linalg.norm(b - a), (c - b) / np.linalg.norm(c - b)
        turn = math.atan2(u[0] * w[1] - u[1] * w[0], float(u @ w))
        cut = radius * math.tan(abs(turn) / 2)
        p, q = b - cut * u, b + cut * w
        normal = np.array([-u[1], u[0]]) * math.copysign(1.0, turn)
        centre = p + radius * normal
        a0 = math.atan2(*(p - centre)[::-1])
        ts = np.linspace(0.0, turn, max(2, int(abs(turn) * radius / spacing)))
        arc = centre + radius * np.column_stack([np.cos(a0 + ts), np.sin(a0 + ts)])
        out += [np.array([out[-1][-1], p]), arc, q[None]]
    out.append(points[-1:])
    return np.vstack(out)


def warehouse_layout(rng: np.random.Generator) -> tuple[np.ndarray, tuple[Obstacle, ...]]:
    """The tour's points (one a step) and the 50 discs of a warehouse instance.

    The tour is a serpentine through the five aisles (up the first from y = 6, down the second, ...; corners
    rounded with 3 m arcs), 2,000 steps at about 0.23 m a step (0.47 m/s).  Discs: the corners of the six shelf
    rows that flank the aisles (24, r = 0.6 m, at x = aisle -/+ 8 -/+ 1 m, y = 13 and 87: where a robot turning
    round a shelf clips it), 15 pillars beside the aisles (r = 0.4 m, 2.5 m off the centre line on alternating
    sides, near y = 30, 50, 70) and 11 pallets on the path (r 0.3-0.45 m, on the aisles' centre lines at
    random heights between the pillars).
    """
    (lo, hi), xs = _AISLE_ENDS, WAREHOUSE_AISLES
    corners = [(xs[0], 6.0)]
    for j, x in enumerate(xs):
        ends = (lo, hi) if j % 2 == 0 else (hi, lo)
        corners += [(x, ends[1])] if j == 0 else [(x, ends[0]), (x, ends[1])]
    tour = fillet(np.array(corners), _TURN_RADIUS)
    seg = np.linalg.norm(np.diff(tour, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    t = np.linspace(0.0, s[-1], WAREHOUSE_STEPS + 1)
    points = np.column_stack([np.interp(t, s, tour[:, 0]), np.interp(t, s, tour[:, 1])])
    shelves = [x + d for x in (xs[0] - 8.0, *(x + 8.0 for x in xs)) for d in (-1.0, 1.0)]
    discs = [Obstacle((x, y), 0.6) for x in shelves for y in _SHELF_ENDS]
    for j, x in enumerate(xs):
        for k, y in enumerate((30.0, 50.0, 70.0)):
            side = 1.0 if (j + k) % 2 == 0 else -1.0
            discs.append(Obstacle((x + 2.5 * side, y + float(rng.uniform(-3, 3))), 0.4))
    slots = [(x, y0) for x in xs for y0 in (20.0, 40.0, 60.0)]  # between the pillars: 5 m clear of them
    for i in rng.choice(len(slots), 11, replace=False):
        x, y0 = slots[int(i)]
        discs.append(
            Obstacle(
                (x + float(rng.uniform(-0.2, 0.2)), y0 + float(rng.uniform(-2.0, 2.0))), float(rng.uniform(0.3, 0.45))
            )
        )
    return points, tuple(discs)


def _warehouse(rng, instance):
    points, discs = warehouse_layout(rng)
    ref = WaypointReference(points=tuple(map(tuple, points)))
    return _DEFAULT.replace(
        reference=ref,
        start=start_on(ref),
        obstacles=discs,
        steps=WAREHOUSE_STEPS,
        limits={"workspace": WAREHOUSE_FLOOR},
    )


FAMILIES: dict[str, Family] = {
    f.name: f
    for f in (
        Family(
            "default",
            "the problem itself (docs/problem.md), every instance the same",
            "240 steps; the default Lissajous (period 100), discs r = 0.5 at (-2, -2) and (1, 2); "
            "taken as it is (each disc leaves 0.5 m to the box, under the 0.6 m rule)",
            _default,
            layout_fixed=True,
        ),
        Family(
            "on-path",
            "1-3 discs centred on the reference",
            "a circle, ellipse, figure-eight or (1, 3) Lissajous, period 100-130 steps, 160 steps; "
            "1-3 discs, r 0.25-0.5, centred on reference points",
            _on_path,
        ),
        Family(
            "field",
            "4-8 discs scattered near the reference, some on it",
            "random loop as on-path; 4-8 discs, r 0.2-0.45, about a third centred on the path, the rest "
            "up to 1 m off it",
            _field,
        ),
        Family(
            "gate",
            "two discs leaving a 0.6-1.0 m gap that the path goes through, and one more",
            "random loop as on-path; gate discs r 0.3-0.45, gap 0.6-1.0 m, its middle up to 0.3 gap "
            "off the path; one disc r 0.25-0.45 up to 0.8 m off the path elsewhere",
            _gate,
        ),
        Family(
            "crossing",
            "a figure-eight with a disc on its self-crossing",
            "A 1.8-2.2 m, B 1.2-1.9 m, period 100-130 steps, 160 steps; disc r 0.25-0.45 within 0.1 m of "
            "the crossing; half the instances one more disc r 0.2-0.35 on a lobe",
            _crossing,
        ),
        Family(
            "waypoints",
            "non-periodic waypoint paths: L turn, zigzag, smooth random spline",
            "shape = instance mod 3 (L turn, zigzag, spline); 0.15-0.35 m per step, up to 180 points, "
            "60-200 steps (the reference holds its last point); 1-2 discs r 0.25-0.45 on straight "
            "stretches, 1 m of path or more from either end",
            _waypoints,
        ),
        Family(
            "held",
            "waypoint paths whose reference stops and holds near a wall, a disc or in mid-box, started off the path",
            "shape = instance mod 3: an L (legs 2-3.5 m) stopping 0.35-0.6 m from the face of the box it runs at, "
            "an L stopping 0.05-0.25 m short of a disc's margin (r 0.3-0.45), or a U held in the middle of the box; "
            "0.25-0.35 m per step, the end held 25-35 steps (longer where the run would be under 60); start 0.2-0.4 m "
            "beside the path, heading within 0.3 rad of it; one more disc r 0.25-0.4 on a straight stretch 1.5 m or "
            "more of path from the end (in half the disc cases)",
            _held,
        ),
        Family(
            "noise",
            "the default layout at 2x and 3x the default noise",
            "even instances 2x, odd 3x the noise std (0.04, 0.04, 0.004); 240 steps; layout as in default",
            _noise,
            layout_fixed=True,
        ),
        Family(
            "fast",
            "a reference whose period is 70-80 steps, faster than v <= 1 on its fast stretches",
            "figure-eight or (1, 3) Lissajous, period 70-80 steps, peak speed > 1 m/s, 2 periods; "
            "1-2 discs r 0.25-0.45 up to 0.5 m off the path",
            _fast,
        ),
        Family(
            "far-start",
            "the robot starts 1-2 m off the path with a random heading",
            "random loop as on-path, 160 steps; start 1-2 m from the path, heading uniform; "
            "1-2 discs r 0.25-0.45 up to 0.5 m off the path",
            _far_start,
        ),
        Family(
            "crowd",
            "social-force pedestrians crossing the problem's own layout (not in 'all')",
            "instance i: (4, 8, 12)[i mod 3] pedestrians, reactive (they keep away from the robot) for i div 3 even, "
            f"blind for odd (0-2 reactive 4/8/12, 3-5 blind 4/8/12, then again); {CROWD_STEPS} steps; r 0.3 m, "
            "0.8-1.2 m/s, edge to edge and respawned, drawn from the run's seed; the default layout",
            _crowd,
            layout_fixed=True,
            in_all=False,
        ),
        Family(
            "patrol",
            "scheduled movers crossing a random loop, whose whole future every controller knows (not in 'all')",
            "random loop as on-path, 160 steps, one disc up to 1 m off the path; movers r 0.25-0.4 m at "
            "0.3-0.7 m/s across the path (2.4-4 m segments): i mod 3 = 0: 1-3 bouncing with the reference's "
            "period (GPI's periodic horizon), 1: 1-3 bouncing or looping at any speed, 2: one crossing once "
            "later (a per-step list) and 0-1 free ones (1 and 2: GPI's finite horizon)",
            _patrol,
            in_all=False,
        ),
        Family(
            "head-on",
            "a walker coming down a straight path (not in 'all')",
            "a 4-5 m straight path through the middle at 0.4-0.6 m/s (60 steps: it holds its end), one disc "
            "r 0.25-0.4 0.8-1.1 m beside it; a walker at 0.8-1.2 m/s from 1-3 m beyond its end back along it "
            "(up to 0.15 m off), once; reactive on even instances, blind on odd",
            _head_on,
            in_all=False,
        ),
        Family(
            "warehouse",
            "the scale case: a 100 m x 100 m floor, 50 discs, a 2,000-step tour through five aisles (not in 'all')",
            "serpentine through aisles at x = 18, 34, 50, 66, 82 m, 0.23 m a step, 3 m arcs at the turns; 24 shelf "
            "corners r 0.6, 15 pillars r 0.4 2.5 m beside the aisles, 11 pallets r 0.3-0.45 on the path",
            _warehouse,
            in_all=False,
        ),
    )
}


def family(name: str) -> Family:
    """The family called ``name``; an unknown name says which one was probably meant."""
    if name in FAMILIES:
        return FAMILIES[name]
    hint = difflib.get_close_matches(name, list(FAMILIES), n=1)
    raise UnknownFamilyError(
        f"unknown family '{name}'"
        + (f" (did you mean '{hint[0]}'?)" if hint else "")
        + f"; families: {', '.join(FAMILIES)}"
    )


def select(spec: str) -> list[Family]:
    """Families from ``all`` or a comma-separated list of names (order kept, duplicates dropped)."""
    names = [s.strip() for s in spec.split(",") if s.strip()]
    if not names:
        raise UnknownFamilyError(f"no family given; families: all, {', '.join(FAMILIES)}")
    if names == ["all"]:
        return [f for f in FAMILIES.values() if f.in_all]
    return [family(n) for n in dict.fromkeys(names)]


def generate(name: str, instance: int) -> Scenario:
    """Instance ``instance`` of family ``name``."""
    return family(name)(instance)
