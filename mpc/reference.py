"""The reference paths a robot tracks: a periodic Lissajous curve or waypoints, one per step.

Each is a frozen, validated dataclass with ``sample(k, dt)`` giving ``(rx, ry, alpha)`` at integer steps ``k``
(:meth:`mpc.scenario.Scenario.reference_at` wraps the heading).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from functools import cached_property

import numpy as np

from .errors import ScenarioError
from .geometry import wrap_angle
from .validate import integer, vector

PERIOD_TOL = 1e-3
"""How far (m, and rad of heading) a periodic Lissajous reference may be from its start after ``period_steps``."""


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
        object.__setattr__(self, "amplitude", vector("reference.amplitude", self.amplitude, 2))
        object.__setattr__(self, "frequency", vector("reference.frequency", self.frequency, 2))
        object.__setattr__(self, "phase", vector("reference.phase", self.phase, 2))
        object.__setattr__(self, "center", vector("reference.center", self.center, 2))
        object.__setattr__(self, "period_steps", integer("reference.period_steps", self.period_steps, 0))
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
        object.__setattr__(self, "points", tuple(vector(f"reference.points[{i}]", p, 2) for i, p in enumerate(pts)))
        object.__setattr__(self, "period_steps", integer("reference.period_steps", self.period_steps, 0))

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
