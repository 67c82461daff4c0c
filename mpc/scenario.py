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

from .agents.spec import PATH_ONLY, Crowd, Mover, crowd_from, movers_from
from .agents.world import AgentWorld
from .errors import ScenarioError
from .geometry import box_distance, disc_distances, wrap_angle
from .reference import PERIOD_TOL, LissajousReference, Reference, WaypointReference
from .validate import check_keys, finite, integer, interval, positive, spd, table, vector

__all__ = [
    "PERIOD_TOL",
    "CostWeights",
    "LissajousReference",
    "Limits",
    "Noise",
    "Obstacle",
    "Reference",
    "Scenario",
    "ScenarioError",
    "WaypointReference",
    "load_scenario",
    "scenario_from_dict",
]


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
        object.__setattr__(self, "v", interval("limits.v", self.v))
        object.__setattr__(self, "w", interval("limits.w", self.w))
        ws = vector("limits.workspace", self.workspace, 4)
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
        object.__setattr__(self, "center", vector("obstacles.center", self.center, 2))
        object.__setattr__(self, "radius", positive("obstacles.radius", self.radius))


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
        std = vector("noise.std", self.std, 3)
        for i, s in enumerate(std):
            if s < 0:
                raise ScenarioError(f"noise.std[{i}]", f"standard deviations must be >= 0, got {s:g}")
        object.__setattr__(self, "std", std)
        object.__setattr__(self, "seed", integer("noise.seed", self.seed, 0))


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
        object.__setattr__(self, "Q", spd("cost.Q", self.Q))
        object.__setattr__(self, "R", spd("cost.R", self.R))
        object.__setattr__(self, "q", positive("cost.q", self.q))
        g = finite("cost.gamma", self.gamma)
        if not 0 < g <= 1:
            raise ScenarioError("cost.gamma", f"must be in (0, 1], got {g:g}")
        object.__setattr__(self, "gamma", g)
        object.__setattr__(self, "horizon", integer("cost.horizon", self.horizon, 1))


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
    agents
        Scheduled movers (:class:`~mpc.agents.spec.Mover`): discs whose whole motion is given, known to every
        controller.
    crowd
        Pedestrians (:class:`~mpc.agents.spec.Crowd`): social-force walkers whose future no controller knows;
        ``None``: none.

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
    agents: tuple[Mover, ...] = ()
    crowd: Crowd | None = None

    def __post_init__(self):
        if not isinstance(self.name, str) or not self.name:
            raise ScenarioError("name", f"must be a non-empty string, got {self.name!r}")
        object.__setattr__(self, "dt", positive("dt", self.dt))
        object.__setattr__(self, "steps", integer("steps", self.steps, 1))
        start = vector("start", self.start, 3)
        object.__setattr__(self, "start", start)
        object.__setattr__(self, "obstacles", tuple(self.obstacles))
        m = finite("safety_margin", self.safety_margin)
        if m < 0:
            raise ScenarioError("safety_margin", f"must be >= 0, got {m:g}")
        object.__setattr__(self, "safety_margin", m)
        if isinstance(self.reference, LissajousReference):
            self.reference.check_period(self.dt)
        self._check_agents()
        d = float(self.clearance(np.array(start[:2])))
        if d < 0:
            raise ScenarioError(
                "start",
                f"({start[0]:g}, {start[1]:g}) is outside the free space "
                f"(signed distance {d:.3f} m); move it out of the obstacles "
                "and inside limits.workspace",
            )

    def _check_agents(self) -> None:
        """The moving discs' types, and where they are at ``t = 0``: out of the static discs and off the robot."""
        object.__setattr__(self, "agents", tuple(self.agents))
        if not all(isinstance(a, Mover) for a in self.agents):
            raise ScenarioError("agents", "must be a list of movers (mpc.agents.Mover)")
        if self.crowd is not None and not isinstance(self.crowd, Crowd):
            raise ScenarioError("crowd", "must be a crowd (mpc.agents.Crowd) or absent")
        starts = [(f"agents[{i}]", a.position(0.0, self.dt), a.radius) for i, a in enumerate(self.agents)]
        ends = []
        if self.crowd is not None:
            self._check_substep(self.crowd.model.substep)
            starts += [
                (f"crowd.walkers[{i}].start", np.array(w.start), self.crowd.radius)
                for i, w in enumerate(self.crowd.walkers)
            ]
            ends = [(f"crowd.walkers[{i}].goal", np.array(w.goal)) for i, w in enumerate(self.crowd.walkers)]
        for key, centre in ends:  # a goal inside a disc is never reached: the walker would push on it for ever
            self._check_outside_discs(key, centre, "its goal is never reached; give a goal in the free space")
        for key, centre, radius in starts:
            self._check_outside_discs(key, centre, "at t = 0; start it in the free space")
            if np.linalg.norm(centre - np.asarray(self.start[:2])) < radius:
                raise ScenarioError(
                    key,
                    f"({centre[0]:g}, {centre[1]:g}) at t = 0 covers the robot's start; start it farther from `start`",
                )

    def _check_outside_discs(self, key: str, centre: np.ndarray, fix: str) -> None:
        """Refuse a moving disc's point ``centre`` inside a static disc (``key`` names it, ``fix`` ends the line)."""
        if not len(self.obstacles):
            return
        inside = disc_distances(centre, self.obstacle_centers, self.obstacle_radii) < 0
        if inside.any():
            i = int(np.flatnonzero(inside)[0])
            raise ScenarioError(key, f"({centre[0]:g}, {centre[1]:g}) is inside obstacles[{i}] {fix}")

    def _check_substep(self, substep: float) -> None:
        """The walkers' integration step must cut the control step into whole substeps."""
        n = self.dt / substep
        if substep > self.dt or abs(n - round(n)) > 1e-9 * max(1.0, n):
            raise ScenarioError(
                "crowd.model.substep",
                f"{substep:g} s does not cut the time step dt = {self.dt:g} s into whole substeps; give dt / n "
                f"(e.g. {self.dt / max(1, round(n)):g})",
            )

    @property
    def has_agents(self) -> bool:
        """Whether anything moves besides the robot (scheduled movers or pedestrians)."""
        return bool(self.agents) or (self.crowd is not None and self.crowd.size > 0)

    def agent_world(self) -> AgentWorld | None:
        """A run's moving world (:class:`~mpc.agents.world.AgentWorld`), or None where nothing moves."""
        if not self.has_agents:
            return None
        return AgentWorld(
            self.agents,
            self.crowd,
            self.dt,
            self.limits.workspace,
            self.obstacle_centers,
            self.obstacle_radii,
            self.start,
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
            **self._agents_dict(),
        }

    def _agents_dict(self) -> dict:
        """``agents`` and ``crowd`` as :meth:`to_dict` writes them, only where the scenario has them (so a scenario
        without agents has the dictionary, and the fingerprint, it always had)."""
        out: dict[str, Any] = {}
        if self.agents:
            out["agents"] = [
                {
                    f.name: _plain(getattr(a, f.name))
                    for f in dataclasses.fields(a)
                    if f.name != "where" and not (a.kind == "steps" and f.name in PATH_ONLY)
                }
                for a in self.agents
            ]
        if self.crowd is not None:
            c = self.crowd
            crowd = {
                f.name: _plain(getattr(c, f.name)) for f in dataclasses.fields(c) if f.name not in ("walkers", "model")
            }
            crowd["walkers"] = [{"start": list(w.start), "goal": list(w.goal), "speed": w.speed} for w in c.walkers]
            crowd["model"] = dataclasses.asdict(c.model)
            out["crowd"] = crowd
        return out


def _plain(v):
    if isinstance(v, tuple):
        return [_plain(x) for x in v]
    return v


# ----------------------------------------------------------------------------- TOML / dict
_SECTIONS: dict[str, type] = {"limits": Limits, "noise": Noise, "cost": CostWeights}
_REFERENCE_KINDS: dict[str, type] = {"lissajous": LissajousReference, "waypoints": WaypointReference}
_TOP_KEYS = (
    "name",
    "dt",
    "steps",
    "start",
    "obstacles",
    "safety_margin",
    "reference",
    "limits",
    "noise",
    "cost",
    "agents",
    "crowd",
)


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
    check_keys("", table("scenario", data), _TOP_KEYS)
    changes: dict[str, Any] = {k: data[k] for k in ("name", "dt", "steps", "start", "safety_margin") if k in data}
    for section, cls in _SECTIONS.items():
        if section in data:
            given = table(section, data[section])
            check_keys(f"{section}.", given, [f.name for f in dataclasses.fields(cls)])
            changes[section] = dataclasses.replace(getattr(base, section), **given)
    if "reference" in data:
        given = dict(table("reference", data["reference"]))
        kind = given.pop("kind", base.reference.kind)
        if kind not in _REFERENCE_KINDS:
            hint = difflib.get_close_matches(str(kind), list(_REFERENCE_KINDS), n=1)
            raise ScenarioError(
                "reference.kind",
                f"unknown kind {kind!r}; use one of {', '.join(_REFERENCE_KINDS)}"
                + (f" (did you mean '{hint[0]}'?)" if hint else ""),
            )
        cls = _REFERENCE_KINDS[kind]
        check_keys("reference.", given, [f.name for f in dataclasses.fields(cls) if f.init])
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
            o = table(f"obstacles[{i}]", o)
            check_keys(f"obstacles[{i}].", o, ["center", "radius"])
            for k in ("center", "radius"):
                if k not in o:
                    raise ScenarioError(f"obstacles[{i}].{k}", "is missing")
            try:
                built.append(Obstacle(o["center"], o["radius"]))
            except ScenarioError as exc:
                key = exc.key.replace("obstacles.", f"obstacles[{i}].")
                raise ScenarioError(key, str(exc).split(": ", 1)[1]) from None
        changes["obstacles"] = tuple(built)
    if "agents" in data:
        changes["agents"] = movers_from(data["agents"])
    if "crowd" in data:
        changes["crowd"] = crowd_from(data["crowd"])
    return dataclasses.replace(base, **changes)


def load_scenario(path: str | Path | None) -> Scenario:
    """Read a TOML scenario file whose keys override the default scenario's (:func:`scenario_from_dict`).

    Parameters
    ----------
    path
        The file, or the name of a scenario that ships with the toolkit (:mod:`mpc.scenarios`:
        ``corner``, ``gpi/s_curve``; a file of that name wins); ``None`` gives the default scenario.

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
    from . import scenarios

    if path is None:
        return Scenario.default()
    p = Path(path)
    bundled = None if p.is_file() else scenarios.find(str(path))
    try:
        text = p.read_text() if bundled is None else bundled.read_text(encoding="utf-8")
    except OSError as exc:
        known = ", ".join(scenarios.names())
        raise ScenarioError(
            "", f"cannot read scenario file {p}: {exc.strerror}; give a TOML file or a bundled name ({known})"
        ) from None
    where = p if bundled is None else f"bundled scenario {path}"
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError("", f"{where}: TOML syntax error: {exc}") from None
    try:
        return scenario_from_dict(data)
    except ScenarioError as exc:
        raise ScenarioError(exc.key, f"{str(exc).split(': ', 1)[-1]} (in {where})") from None
