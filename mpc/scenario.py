"""The tracking problem as data: frozen, validated dataclasses and their TOML form.

A :class:`Scenario` holds everything that defines a run: time step, length,
start state, reference, limits, obstacles (with a safety margin), noise, cost
weights and horizon.  :meth:`Scenario.default` is the problem of docs/problem.md to
the digit; :func:`load_scenario` reads a TOML file whose keys override it.

Every constructor validates its arguments and raises :class:`ScenarioError`,
whose message names the offending key and says how to fix it.
"""

from __future__ import annotations

import dataclasses
import difflib
import hashlib
import json
import math
import tomllib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path
from typing import Any

import numpy as np

from .errors import ScenarioError
from .geometry import box_distance, wrap_angle

PERIOD_TOL = 1e-3
"""How far (m, and rad of heading) a periodic Lissajous reference may be from its start after ``period_steps``."""


# ----------------------------------------------------------------------------- checks
def _finite(key: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise ScenarioError(key, f"must be a number, got {type(value).__name__} {value!r}")
    v = float(value)
    if not math.isfinite(v):
        raise ScenarioError(key, f"must be finite, got {v}")
    return v


def _positive(key: str, value: float) -> float:
    v = _finite(key, value)
    if v <= 0:
        raise ScenarioError(key, f"must be > 0, got {v:g}")
    return v


def _int(key: str, value: Any, minimum: int) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        raise ScenarioError(key, f"must be an integer, got {type(value).__name__} {value!r}")
    if value < minimum:
        raise ScenarioError(key, f"must be >= {minimum}, got {value}")
    return int(value)


def _vector(key: str, value: Any, n: int) -> tuple[float, ...]:
    if isinstance(value, (str, bytes)) or not isinstance(value, (Sequence, np.ndarray)):
        raise ScenarioError(key, f"must be a list of {n} numbers, got {value!r}")
    if len(value) != n:
        raise ScenarioError(key, f"must have {n} entries, got {len(value)}")
    return tuple(_finite(f"{key}[{i}]", v) for i, v in enumerate(value))


def _interval(key: str, value: Any) -> tuple[float, float]:
    lo, hi = _vector(key, value, 2)
    if not lo < hi:
        raise ScenarioError(key, f"must be [low, high] with low < high, got [{lo:g}, {hi:g}]")
    return lo, hi


def _spd(key: str, value: Any) -> tuple[tuple[float, float], tuple[float, float]]:
    """A scalar (that multiple of the identity) or a 2x2 symmetric positive definite matrix."""
    if isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(value, bool):
        s = _finite(key, value)
        m = ((s, 0.0), (0.0, s))
    else:
        if isinstance(value, (str, bytes)) or not isinstance(value, (Sequence, np.ndarray)) or len(value) != 2:
            raise ScenarioError(key, f"must be a number or a 2x2 matrix [[a, b], [b, c]], got {value!r}")
        (a00, a01), (a10, a11) = (_vector(f"{key}[{i}]", row, 2) for i, row in enumerate(value))
        m = ((a00, a01), (a10, a11))
    a = np.array(m)
    if abs(a[0, 1] - a[1, 0]) > 1e-12 * max(1.0, abs(a).max()):
        raise ScenarioError(key, f"must be symmetric, got {a.tolist()}")
    eig = np.linalg.eigvalsh(a)
    if eig.min() <= 0:
        raise ScenarioError(
            key,
            f"must be positive definite, got eigenvalues {eig.round(6).tolist()}; "
            "use a positive number or a matrix with positive eigenvalues",
        )
    return m


# ----------------------------------------------------------------------------- references
@dataclass(frozen=True)
class LissajousReference:
    """A Lissajous curve sampled at the steps: ``r(k) = c + (A sin(a k dt + phi_x), B sin(b k dt + phi_y))``.

    The heading is the tangent's direction,
    ``alpha(k) = atan2(B b cos(b k dt + phi_y), A a cos(a k dt + phi_x))``, and ``k`` is taken
    modulo ``period_steps`` (0: not periodic).  The defaults are the problem's curve.

    Parameters
    ----------
    amplitude
        ``(A, B)``, metres.
    frequency
        ``(a, b)``, rad/s; by default ``a = 2 pi / 50`` and ``b = 3 a``.
    phase
        ``(phi_x, phi_y)``, rad.
    center
        ``c``, the curve's centre, metres.
    period_steps
        The period in steps: the curve must be back at its start after it (within :data:`PERIOD_TOL`),
        or the scenario is refused; 0 for a reference that does not wrap.

    Raises
    ------
    ScenarioError
        A value of the wrong form, or a curve that does not move.
    """

    amplitude: tuple[float, float] = (2.0, 2.0)
    frequency: tuple[float, float] = (2 * math.pi / 50, 3 * (2 * math.pi / 50))  # a, b = 3a
    phase: tuple[float, float] = (math.pi / 2, 0.0)
    center: tuple[float, float] = (0.0, 0.0)
    period_steps: int = 100
    kind: str = field(default="lissajous", init=False)

    def __post_init__(self):
        object.__setattr__(self, "amplitude", _vector("reference.amplitude", self.amplitude, 2))
        object.__setattr__(self, "frequency", _vector("reference.frequency", self.frequency, 2))
        object.__setattr__(self, "phase", _vector("reference.phase", self.phase, 2))
        object.__setattr__(self, "center", _vector("reference.center", self.center, 2))
        object.__setattr__(self, "period_steps", _int("reference.period_steps", self.period_steps, 0))
        if all(a == 0 for a in self.amplitude) or all(f == 0 for f in self.frequency):
            raise ScenarioError(
                "reference.amplitude", "the curve does not move; give a non-zero amplitude and frequency"
            )

    def sample(self, k, dt: float) -> np.ndarray:
        """Reference ``(rx, ry, alpha)`` at integer steps ``k`` (any shape), shape ``k.shape + (3,)``."""
        k = np.asarray(k)
        if self.period_steps:
            k = np.mod(k, self.period_steps)
        (A, B), (a, b), (px, py), (cx, cy) = self.amplitude, self.frequency, self.phase, self.center
        t = k * dt
        rx = cx + A * np.sin(a * t + px)
        ry = cy + B * np.sin(b * t + py)
        alpha = np.arctan2(B * b * np.cos(b * t + py), A * a * np.cos(a * t + px))
        return np.stack([rx, ry, alpha], axis=-1)

    def check_period(self, dt: float) -> None:
        """Refuse a ``period_steps`` after which the curve is not back at its start (the wrap would jump)."""
        P = self.period_steps
        if not P:
            return
        ends = dataclasses.replace(self, period_steps=0).sample(np.array([0, P]), dt)
        gap = float(np.hypot(*(ends[1, :2] - ends[0, :2])))
        turn = abs(float(wrap_angle(ends[1, 2] - ends[0, 2])))
        if gap > PERIOD_TOL or turn > PERIOD_TOL:
            laps = ", ".join(
                f"{2 * math.pi / (abs(f) * dt):.6g}"
                for a, f in zip(self.amplitude, self.frequency, strict=True)
                if a and f
            )
            raise ScenarioError(
                "reference.period_steps",
                f"after {P} steps of dt = {dt:g} s the curve is {gap:.3g} m and {turn:.3g} rad from its start, so "
                f"the wrap would jump (one lap per axis takes {laps} steps); set period_steps to a whole number "
                "of laps of every axis, frequencies 2 pi n / (period_steps dt), or 0 for no wrap",
            )


@dataclass(frozen=True)
class WaypointReference:
    """A reference given point by point, one per step; the heading points to the next point.

    After the last point the reference stays there with its last heading, unless
    ``period_steps > 0``, in which case ``k`` is taken modulo it.  A point equal to the next
    keeps the heading of the last point that moved.

    Parameters
    ----------
    points
        ``[(x, y), ...]``, at least two, metres.
    period_steps
        ``k`` is taken modulo this (0: the reference holds its last point after the end).

    Raises
    ------
    ScenarioError
        Fewer than two points, or a point of the wrong form.
    """

    points: tuple[tuple[float, float], ...] = ()
    period_steps: int = 0
    kind: str = field(default="waypoints", init=False)

    def __post_init__(self):
        pts = self.points
        if isinstance(pts, (str, bytes)) or not isinstance(pts, (Sequence, np.ndarray)) or len(pts) < 2:
            raise ScenarioError("reference.points", "needs at least two waypoints [[x, y], ...]")
        object.__setattr__(self, "points", tuple(_vector(f"reference.points[{i}]", p, 2) for i, p in enumerate(pts)))
        object.__setattr__(self, "period_steps", _int("reference.period_steps", self.period_steps, 0))

    @cached_property
    def _table(self) -> np.ndarray:
        p = np.array(self.points)
        nxt = np.roll(p, -1, axis=0) if self.period_steps == len(p) else np.vstack([p[1:], p[-1:]])
        d = nxt - p
        moving = np.linalg.norm(d, axis=1) > 1e-12
        heading = np.arctan2(d[:, 1], d[:, 0])
        # A point that does not move keeps the heading of the last one that did.
        idx = np.maximum.accumulate(np.where(moving, np.arange(len(p)), 0))
        heading = np.where(moving[idx], heading[idx], heading[np.argmax(moving)] if moving.any() else 0.0)
        return np.column_stack([p, heading])

    def sample(self, k, dt: float) -> np.ndarray:
        """Reference ``(rx, ry, alpha)`` at integer steps ``k`` (any shape), shape ``k.shape + (3,)``."""
        k = np.asarray(k)
        if self.period_steps:
            k = np.mod(k, self.period_steps)
        return self._table[np.clip(k, 0, len(self.points) - 1)]


Reference = LissajousReference | WaypointReference


@dataclass(frozen=True)
class Limits:
    """The control bounds and the workspace.

    Parameters
    ----------
    v
        ``(v_min, v_max)``, the forward speed's bounds, m/s.
    w
        ``(w_min, w_max)``, the turn rate's bounds, rad/s.
    workspace
        ``(xmin, xmax, ymin, ymax)``, the box the robot must stay in, metres.
    """

    v: tuple[float, float] = (0.0, 1.0)
    w: tuple[float, float] = (-1.0, 1.0)
    workspace: tuple[float, float, float, float] = (-3.0, 3.0, -3.0, 3.0)

    def __post_init__(self):
        object.__setattr__(self, "v", _interval("limits.v", self.v))
        object.__setattr__(self, "w", _interval("limits.w", self.w))
        ws = _vector("limits.workspace", self.workspace, 4)
        if not (ws[0] < ws[1] and ws[2] < ws[3]):
            raise ScenarioError(
                "limits.workspace", f"must be [xmin, xmax, ymin, ymax] with xmin < xmax and ymin < ymax, got {list(ws)}"
            )
        object.__setattr__(self, "workspace", ws)

    @property
    def u_min(self) -> np.ndarray:
        """``(v_min, w_min)``."""
        return np.array([self.v[0], self.w[0]])

    @property
    def u_max(self) -> np.ndarray:
        """``(v_max, w_max)``."""
        return np.array([self.v[1], self.w[1]])


@dataclass(frozen=True)
class Obstacle:
    """A disc the robot must stay out of.

    Parameters
    ----------
    center
        ``(x, y)``, metres.
    radius
        Metres, ``> 0``; the controllers keep the scenario's ``safety_margin`` beyond it.
    """

    center: tuple[float, float]
    radius: float

    def __post_init__(self):
        object.__setattr__(self, "center", _vector("obstacles.center", self.center, 2))
        object.__setattr__(self, "radius", _positive("obstacles.radius", self.radius))


@dataclass(frozen=True)
class Noise:
    """Independent zero-mean Gaussian motion noise, added to every step's state.

    Parameters
    ----------
    std
        Standard deviations of the ``(x, y, theta)`` components (m, m, rad), each ``>= 0``.
    seed
        The seed a run uses when it is given none (:func:`mpc.simulate.simulate`).
    """

    std: tuple[float, float, float] = (0.04, 0.04, 0.004)
    seed: int = 10

    def __post_init__(self):
        std = _vector("noise.std", self.std, 3)
        for i, s in enumerate(std):
            if s < 0:
                raise ScenarioError(f"noise.std[{i}]", f"standard deviations must be >= 0, got {s:g}")
        object.__setattr__(self, "std", std)
        object.__setattr__(self, "seed", _int("noise.seed", self.seed, 0))


@dataclass(frozen=True)
class CostWeights:
    """The tracking cost's weights and the MPCs' horizon.

    The stage cost is ``l(e, u) = p~' Q p~ + q (1 - cos e_theta)^2 + u' R u`` and the terminal cost
    ``l_T(e) = p~' Q p~ + q (1 - cos e_theta)`` (:class:`mpc.cost.TrackingCost`).

    Parameters
    ----------
    Q
        Position weight: a number (that multiple of the identity) or a symmetric positive definite
        2x2 matrix.
    q
        Heading weight, ``> 0``.
    R
        Control weight, like ``Q``.
    gamma
        Discount per step, in ``(0, 1]``.
    horizon
        The receding-horizon controllers' ``T``, in steps.
    """

    Q: Any = 10.0
    q: float = 10.0
    R: Any = 5.0
    gamma: float = 1.0
    horizon: int = 10

    def __post_init__(self):
        object.__setattr__(self, "Q", _spd("cost.Q", self.Q))
        object.__setattr__(self, "R", _spd("cost.R", self.R))
        object.__setattr__(self, "q", _positive("cost.q", self.q))
        g = _finite("cost.gamma", self.gamma)
        if not 0 < g <= 1:
            raise ScenarioError("cost.gamma", f"must be in (0, 1], got {g:g}")
        object.__setattr__(self, "gamma", g)
        object.__setattr__(self, "horizon", _int("cost.horizon", self.horizon, 1))


DEFAULT_OBSTACLES = (Obstacle((-2.0, -2.0), 0.5), Obstacle((1.0, 2.0), 0.5))
DEFAULT_SAFETY_MARGIN = 0.15


@dataclass(frozen=True)
class Scenario:
    """Everything that defines a run: time step, length, start, reference, limits, obstacles, noise, cost.

    Frozen and validated: every field is checked when the scenario is made, and a bad value raises
    :class:`ScenarioError` naming its key (``cost.Q``, ``reference.period_steps``) and how to fix it.
    ``Scenario()`` (or :meth:`default`) is the problem of docs/problem.md.

    Parameters
    ----------
    name
        A non-empty name, used in every table.
    dt
        Time step, seconds.
    steps
        Control steps of a run.
    start
        Initial state ``(px, py, theta)``; must lie in the free space.
    reference
        The path to follow: a :class:`LissajousReference` or a :class:`WaypointReference`.
    limits
        Control bounds and workspace.
    obstacles
        Discs the robot must stay out of.
    safety_margin
        The margin (m) the controllers keep round the discs and inside the box when they plan;
        collisions are always counted against the free space itself.
    noise
        The motion noise and the default seed.
    cost
        Cost weights and horizon.

    Raises
    ------
    ScenarioError
        A value of the wrong form or out of range, a periodic reference that does not close, or a
        start outside the free space.

    Examples
    --------
    >>> sc = Scenario.default().replace(cost={"horizon": 15}, safety_margin=0.2)
    >>> sc.cost.horizon, sc.safety_margin
    (15, 0.2)
    """

    name: str = "default"
    dt: float = 0.5
    steps: int = 240
    start: tuple[float, float, float] = (1.5, 0.0, math.pi / 2)
    reference: Reference = field(default_factory=LissajousReference)
    limits: Limits = field(default_factory=Limits)
    obstacles: tuple[Obstacle, ...] = DEFAULT_OBSTACLES
    safety_margin: float = DEFAULT_SAFETY_MARGIN
    noise: Noise = field(default_factory=Noise)
    cost: CostWeights = field(default_factory=CostWeights)

    def __post_init__(self):
        if not isinstance(self.name, str) or not self.name:
            raise ScenarioError("name", f"must be a non-empty string, got {self.name!r}")
        object.__setattr__(self, "dt", _positive("dt", self.dt))
        object.__setattr__(self, "steps", _int("steps", self.steps, 1))
        start = _vector("start", self.start, 3)
        object.__setattr__(self, "start", start)
        object.__setattr__(self, "obstacles", tuple(self.obstacles))
        m = _finite("safety_margin", self.safety_margin)
        if m < 0:
            raise ScenarioError("safety_margin", f"must be >= 0, got {m:g}")
        object.__setattr__(self, "safety_margin", m)
        if isinstance(self.reference, LissajousReference):
            self.reference.check_period(self.dt)
        d = float(self.clearance(np.array(start[:2])))
        if d < 0:
            raise ScenarioError(
                "start",
                f"({start[0]:g}, {start[1]:g}) is outside the free space "
                f"(signed distance {d:.3f} m); move it out of the obstacles "
                "and inside limits.workspace",
            )

    # -- the default ----------------------------------------------------------
    @classmethod
    def default(cls) -> Scenario:
        """The problem of docs/problem.md, every constant as stated there (the same as ``Scenario()``)."""
        return cls()

    # -- derived quantities -----------------------------------------------------
    @cached_property
    def obstacle_centers(self) -> np.ndarray:
        """The discs' centres, ``(n_obs, 2)``."""
        return np.array([o.center for o in self.obstacles], dtype=float).reshape(-1, 2)

    @cached_property
    def obstacle_radii(self) -> np.ndarray:
        """The discs' radii, ``(n_obs,)``."""
        return np.array([o.radius for o in self.obstacles], dtype=float)

    def clearance(self, points: np.ndarray) -> np.ndarray:
        """Signed distance to the free space's boundary.

        ``d(p) = min(p_x - xmin, xmax - p_x, p_y - ymin, ymax - p_y, min_i ||p - c_i|| - r_i)``: positive
        in the free space, negative inside a disc or outside the box.  The safety margin is not
        subtracted.

        Parameters
        ----------
        points
            Positions ``(..., 2)``, any leading shape.

        Returns
        -------
        numpy.ndarray
            Distances, shape ``points.shape[:-1]``, metres.
        """
        p = np.asarray(points, dtype=float)
        d = np.array(box_distance(p, self.limits.workspace), dtype=float)
        for c, r in zip(self.obstacle_centers, self.obstacle_radii, strict=True):  # one disc at a time: memory
            np.minimum(d, np.hypot(p[..., 0] - c[0], p[..., 1] - c[1]) - r, out=d)  # of the points, not x discs
        return d

    def reference_at(self, k) -> np.ndarray:
        """The reference at integer step(s) ``k``.

        Parameters
        ----------
        k
            A step index or an array of them (any shape); a periodic reference takes it modulo its
            period, a waypoint reference holds its last point after the end.

        Returns
        -------
        numpy.ndarray
            ``(rx, ry, alpha)``, shape ``np.shape(k) + (3,)``, with ``alpha`` wrapped to ``[-pi, pi)``.
        """
        r = np.array(self.reference.sample(k, self.dt), dtype=float)
        r[..., 2] = wrap_angle(r[..., 2])
        return r

    def reference_window(self, k: int, n: int) -> np.ndarray:
        """``n`` reference samples from step ``k``, the heading unwrapped (continuous) from ``alpha(k)``.

        Controllers plan against this window, so that heading differences along a plan stay small
        even where ``alpha`` jumps by ``2 pi``.

        Parameters
        ----------
        k
            The first step.
        n
            The number of samples (``T + 1`` for a plan of horizon ``T``).

        Returns
        -------
        numpy.ndarray
            ``(n, 3)``: ``(rx, ry, alpha)`` at steps ``k .. k + n - 1``; the first heading is wrapped to
            ``[-pi, pi)``, the others differ from their neighbours by less than ``pi``.
        """
        r = self.reference_at(np.arange(k, k + n))
        r[:, 2] = np.unwrap(r[:, 2])
        return r

    def error(self, x: np.ndarray, k) -> np.ndarray:
        """The tracking error of state(s) ``x`` at step(s) ``k``.

        ``e = (px - rx, py - ry, wrap(theta - alpha))`` against :meth:`reference_at`.

        Parameters
        ----------
        x
            States ``(..., 3)``.
        k
            Step index or indices, broadcasting with ``x``'s leading shape.

        Returns
        -------
        numpy.ndarray
            Errors, the broadcast shape ``(..., 3)``, the heading error in ``[-pi, pi)``.
        """
        x = np.asarray(x, dtype=float)
        r = self.reference_at(k)
        e = x - r
        e[..., 2] = wrap_angle(e[..., 2])
        return e

    def fingerprint(self, exclude: Sequence[str] = ()) -> str:
        """A short hash of everything that defines the problem except the noise seed.

        Parameters
        ----------
        exclude
            Further (dotted) keys that do not matter to the caller: a GPI policy, for one, does not
            depend on ``steps`` or ``cost.horizon``.

        Returns
        -------
        str
            16 hexadecimal digits of the SHA-256 of :meth:`to_dict` without those keys.
        """
        d = self.to_dict()
        for key in ("noise.seed", *exclude):
            section, _, name = key.rpartition(".")
            (d[section] if section else d).pop(name, None)
        return hashlib.sha256(json.dumps(d, sort_keys=True).encode()).hexdigest()[:16]

    def replace(self, **changes) -> Scenario:
        """A copy with some fields replaced, validated like a new scenario.

        Parameters
        ----------
        **changes
            Top-level fields and their new values.  ``limits``, ``noise`` and ``cost`` also accept
            a dict of the fields to change in that section: ``replace(cost={"horizon": 15})``.

        Returns
        -------
        Scenario
            The new scenario (this one is frozen and unchanged).

        Raises
        ------
        ScenarioError
            A new value is invalid.
        """
        for section in ("limits", "noise", "cost"):
            if isinstance(changes.get(section), Mapping):
                changes[section] = dataclasses.replace(getattr(self, section), **changes[section])
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict:
        """The TOML-shaped dictionary of this scenario, every key given (:func:`scenario_from_dict` inverts it)."""
        ref = {"kind": self.reference.kind}
        ref.update(
            {
                f.name: _plain(getattr(self.reference, f.name))
                for f in dataclasses.fields(self.reference)
                if f.name != "kind"
            }
        )
        return {
            "name": self.name,
            "dt": self.dt,
            "steps": self.steps,
            "start": list(self.start),
            "safety_margin": self.safety_margin,
            "obstacles": [{"center": list(o.center), "radius": o.radius} for o in self.obstacles],
            "reference": ref,
            "limits": {k: list(v) for k, v in dataclasses.asdict(self.limits).items()},
            "noise": {"std": list(self.noise.std), "seed": self.noise.seed},
            "cost": {
                "Q": _plain(self.cost.Q),
                "q": self.cost.q,
                "R": _plain(self.cost.R),
                "gamma": self.cost.gamma,
                "horizon": self.cost.horizon,
            },
        }


def _plain(v):
    if isinstance(v, tuple):
        return [_plain(x) for x in v]
    return v


# ----------------------------------------------------------------------------- TOML / dict
_SECTIONS: dict[str, type] = {"limits": Limits, "noise": Noise, "cost": CostWeights}
_REFERENCE_KINDS: dict[str, type] = {"lissajous": LissajousReference, "waypoints": WaypointReference}
_TOP_KEYS = ("name", "dt", "steps", "start", "obstacles", "safety_margin", "reference", "limits", "noise", "cost")


def _check_keys(where: str, given: Mapping, allowed: Sequence[str]) -> None:
    for key in given:
        if key not in allowed:
            hint = difflib.get_close_matches(str(key), allowed, n=1)
            fix = f"; did you mean '{hint[0]}'?" if hint else f"; allowed keys: {', '.join(allowed)}"
            raise ScenarioError(f"{where}{key}", f"unknown key{fix}")


def _table(key: str, value: Any) -> Mapping:
    if not isinstance(value, Mapping):
        raise ScenarioError(key, f"must be a table of keys, got {type(value).__name__} {value!r}")
    return value


def scenario_from_dict(data: Mapping, base: Scenario | None = None) -> Scenario:
    """Build a scenario from a TOML-shaped mapping; a key it leaves out keeps ``base``'s value.

    The mapping has the top-level keys ``name``, ``dt``, ``steps``, ``start``, ``safety_margin``,
    ``obstacles`` (a list, which replaces the base's list), and the sections ``reference``, ``limits``,
    ``noise`` and ``cost`` (tables whose keys override the base's one by one).  A ``reference.kind``
    other than the base's starts from that kind's defaults.

    Parameters
    ----------
    data
        The mapping, as ``tomllib`` reads a scenario file or as :meth:`Scenario.to_dict` writes one.
    base
        The scenario the mapping overrides; ``None``: the default scenario.

    Returns
    -------
    Scenario
        The validated scenario.

    Raises
    ------
    ScenarioError
        An unknown key (with the closest known one), a value of the wrong form, or a scenario that
        does not validate.
    """
    base = base or Scenario.default()
    _check_keys("", _table("scenario", data), _TOP_KEYS)
    changes: dict[str, Any] = {k: data[k] for k in ("name", "dt", "steps", "start", "safety_margin") if k in data}
    for section, cls in _SECTIONS.items():
        if section in data:
            given = _table(section, data[section])
            _check_keys(f"{section}.", given, [f.name for f in dataclasses.fields(cls)])
            changes[section] = dataclasses.replace(getattr(base, section), **given)
    if "reference" in data:
        given = dict(_table("reference", data["reference"]))
        kind = given.pop("kind", base.reference.kind)
        if kind not in _REFERENCE_KINDS:
            hint = difflib.get_close_matches(str(kind), list(_REFERENCE_KINDS), n=1)
            raise ScenarioError(
                "reference.kind",
                f"unknown kind {kind!r}; use one of {', '.join(_REFERENCE_KINDS)}"
                + (f" (did you mean '{hint[0]}'?)" if hint else ""),
            )
        cls = _REFERENCE_KINDS[kind]
        _check_keys("reference.", given, [f.name for f in dataclasses.fields(cls) if f.init])
        if kind == base.reference.kind:
            changes["reference"] = dataclasses.replace(base.reference, **given)
        else:
            changes["reference"] = cls(**given)
    if "obstacles" in data:
        obs = data["obstacles"]
        if not isinstance(obs, (list, tuple)):
            raise ScenarioError(
                "obstacles", "must be a list of [[obstacles]] tables (center = [x, y], radius = r), or []"
            )
        built = []
        for i, o in enumerate(obs):
            o = _table(f"obstacles[{i}]", o)
            _check_keys(f"obstacles[{i}].", o, ["center", "radius"])
            for k in ("center", "radius"):
                if k not in o:
                    raise ScenarioError(f"obstacles[{i}].{k}", "is missing")
            try:
                built.append(Obstacle(o["center"], o["radius"]))
            except ScenarioError as exc:
                key = exc.key.replace("obstacles.", f"obstacles[{i}].")
                raise ScenarioError(key, str(exc).split(": ", 1)[1]) from None
        changes["obstacles"] = tuple(built)
    return dataclasses.replace(base, **changes)


def load_scenario(path: str | Path | None) -> Scenario:
    """Read a TOML scenario file whose keys override the default scenario's (:func:`scenario_from_dict`).

    Parameters
    ----------
    path
        The file; ``None`` gives the default scenario.

    Returns
    -------
    Scenario
        The validated scenario.

    Raises
    ------
    ScenarioError
        The file cannot be read, is not valid TOML, or does not describe a valid scenario; the
        message names the key and the file.
    """
    if path is None:
        return Scenario.default()
    p = Path(path)
    try:
        text = p.read_text()
    except OSError as exc:
        raise ScenarioError("", f"cannot read scenario file {p}: {exc.strerror}") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError("", f"{p}: TOML syntax error: {exc}") from None
    try:
        return scenario_from_dict(data)
    except ScenarioError as exc:
        raise ScenarioError(exc.key, f"{str(exc).split(': ', 1)[-1]} (in {p})") from None
