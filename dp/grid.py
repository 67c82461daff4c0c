"""Grids of the error state ``(t, e_theta, e_x, e_y)`` and of the controls, and interpolation on them.

State grid
----------
The stages (``t = k mod P`` on a periodic reference, ``t = k`` on a finite horizon: see
:mod:`dp.model`) each hold a tensor grid of the error ``e = (e_x, e_y, e_theta)``; arrays are
laid out ``(stages, n_theta, n_x, n_y)`` (heading first, then position), so that one stage's
value is a ``(n_theta, n_x, n_y)`` block.

A position axis has ``n`` nodes on ``[-L, L]``, placed as ``x_j = L w(s_j)`` with
``s_j`` uniform on ``[-1, 1]`` and the warp

    w(s) = (1 - c) s + c s^3,        0 <= c < 1,

which is monotone, keeps the end points and makes the spacing near zero ``1 - c``
times the uniform one (``(1 + 2c)`` times it at the ends): ``c = 0`` is uniform,
``c > 0`` concentrates nodes near zero error.  ``n_far`` outer nodes a side continue the
axis from ``L`` to ``L_far`` (``far_xy``) with cells growing geometrically from the last
inner cell ``h``: offsets ``h r, h (r + r^2), ..., h (r + ... + r^n_far) = L_far - L``
(:func:`geometric_offsets` finds ``r``), so that errors as large as the workspace are on the
grid while the nodes stay concentrated near zero.  The heading axis is periodic on
``[-pi, pi)`` (``n`` nodes, ``s_j = -1 + 2j/n``, the same warp; the cell between the
last node and ``-pi + 2 pi`` closes the circle).

Interpolation
-------------
Values between nodes are multilinear (tensor-product hat functions ``phi_j``):

    V(e) ~= sum_j V_j prod_axes phi_{j_a}(e_a)

On each axis the two nodes around ``x`` get weights ``1 - f`` and ``f`` with
``f = (x - x_lo) / (x_hi - x_lo)``; the weights are non-negative, sum to one and
reproduce linear functions exactly (``sum_j phi_j(x) x_j = x``).  Outside a
non-periodic axis the point is held at the end node (constant extrapolation);
:meth:`Axis.excess` reports by how much, so the model can charge for it and the controller
can report it.

Control grid
------------
``n_v x n_w`` controls, uniform over the scenario's ``[v_min, v_max] x [w_min, w_max]``,
ordered with ``w`` fastest: control ``a = i_v n_w + i_w``.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass
from functools import cached_property
from typing import Any

import numpy as np

from mpc.errors import GridError
from mpc.geometry import wrap_angle
from mpc.scenario import Scenario

#: the most nodes or controls along one axis (a larger grid would not fit in memory anyway)
MAX_NODES = 201


# ----------------------------------------------------------------------------- one axis
@dataclass(frozen=True)
class Axis:
    """Nodes on ``[-half_width, half_width]`` (or the periodic circle ``[-pi, pi)``)."""

    n: int  # nodes in all, the outer ones included
    half_width: float = math.pi
    cluster: float = 0.0
    periodic: bool = False
    n_far: int = 0  # of the n, how many lie beyond half_width on each side
    far_width: float = 0.0  # where the outer nodes end (> half_width when n_far > 0)

    def __post_init__(self):
        if not isinstance(self.n, (int, np.integer)) or self.n < 2:
            raise GridError(f"an axis needs at least 2 nodes, got {self.n!r}")
        if not (0.0 <= self.cluster < 1.0):
            raise GridError(f"cluster must be in [0, 1), got {self.cluster!r}")
        if not self.periodic and not (self.half_width > 0 and math.isfinite(self.half_width)):
            raise GridError(f"half_width must be > 0, got {self.half_width!r}")
        if self.n_far and (self.periodic or self.n - 2 * self.n_far < 2 or not self.far_width > self.half_width):
            raise GridError(
                f"outer nodes need an open axis with >= 2 inner nodes and far_width > half_width, "
                f"got n={self.n}, n_far={self.n_far}, far_width={self.far_width!r}"
            )

    @cached_property
    def nodes(self) -> np.ndarray:
        if self.periodic:
            s = -1.0 + 2.0 * np.arange(self.n) / self.n
            return math.pi * self._warp(s)
        inner = self.half_width * self._warp(np.linspace(-1.0, 1.0, self.n - 2 * self.n_far))
        if not self.n_far:
            return inner
        outer = self.half_width + geometric_offsets(inner[-1] - inner[-2], self.n_far, self.far_width - self.half_width)
        return np.concatenate([-outer[::-1], inner, outer])

    def _warp(self, s: np.ndarray) -> np.ndarray:
        c = self.cluster
        return (1.0 - c) * s + c * s**3

    @property
    def lo(self) -> float:
        return float(self.nodes[0])

    @property
    def hi(self) -> float:
        return float(self.nodes[-1])

    @cached_property
    def _ext(self) -> np.ndarray:
        """Nodes with the periodic closure appended (``x_0 + 2 pi``)."""
        return np.append(self.nodes, self.nodes[0] + 2 * math.pi) if self.periodic else self.nodes

    @cached_property
    def spacing(self) -> np.ndarray:
        """Cell widths, ``n`` of them on a periodic axis (the last closes the circle), else ``n - 1``."""
        return np.diff(self._ext)

    def locate(self, x) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(lo, hi, f)``: the cell's node indices and the weight ``f`` of ``hi`` (``1 - f`` of ``lo``).

        Points off a non-periodic axis are clamped onto it; periodic points are wrapped.
        """
        x = np.asarray(x, dtype=float)
        ext = self._ext
        if self.periodic:
            x = wrap_angle(x)
            x = np.where(x < ext[0], x + 2 * math.pi, x)
            ncell = self.n
        else:
            x = np.clip(x, ext[0], ext[-1])
            ncell = self.n - 1
        lo = np.clip(np.searchsorted(ext, x, side="right") - 1, 0, ncell - 1)
        f = (x - ext[lo]) / (ext[lo + 1] - ext[lo])
        f = np.clip(f, 0.0, 1.0)
        hi = (lo + 1) % self.n if self.periodic else lo + 1
        return lo, hi, f

    def excess(self, x) -> np.ndarray:
        """How far ``x`` lies outside the axis (0 inside, and always 0 on a periodic axis)."""
        x = np.asarray(x, dtype=float)
        if self.periodic:
            return np.zeros_like(x)
        return np.maximum(x - self.hi, 0.0) + np.maximum(self.lo - x, 0.0)

    def noise_kernel(self, sigma: float, cutoff: float = 0.0) -> np.ndarray | None:
        """Node-to-node Gaussian noise kernel ``B`` (``n x n``, rows sum to one), or ``None`` for none.

        One application moves node ``i`` to its neighbours ``i -/+ 1`` (distances ``h-``, ``h+``)
        with probabilities ``p- = s^2 / (h- (h- + h+))`` and ``p+ = s^2 / (h+ (h- + h+))``,
        which gives exactly mean ``x_i`` and variance ``s^2``; ``B`` is ``m`` applications with
        ``s^2 = sigma^2 / m`` and ``m`` the smallest count keeping ``p- + p+ <= 1`` (variances of
        independent steps add, so ``B`` has mean ``x_i`` and variance ``sigma^2``).  On a
        non-periodic axis the end nodes keep the half of the kernel that would leave the grid
        (clamping, like the interpolation), which biases their mean inward by less than
        ``sigma^2 / (2 h)``.  If the largest neighbour probability is below ``cutoff`` the noise is
        finer than the grid can represent (the interpolation's own spread dominates) and ``None``
        is returned: the axis is treated as noise-free.
        """
        if sigma <= 0:
            return None
        h = self.spacing
        n = self.n
        if self.periodic:
            hm, hp = np.roll(h, 1), h.copy()  # left and right cell of node i
        else:  # an end node: mirror its one cell
            hm = np.concatenate([[h[0]], h])
            hp = np.concatenate([h, [h[-1]]])
        m = max(1, math.ceil(sigma**2 / (hm * hp).min() - 1e-12))
        s2 = sigma**2 / m
        pm = s2 / (hm * (hm + hp))
        pp = s2 / (hp * (hm + hp))
        if max(pm.max(), pp.max()) < cutoff:
            return None
        i = np.arange(n)
        B1 = np.zeros((n, n))
        if self.periodic:
            B1[i, i] = 1.0 - pm - pp
            np.add.at(B1, (i, (i - 1) % n), pm)
            np.add.at(B1, (i, (i + 1) % n), pp)
        else:  # the step that would leave the grid stays on the end node
            B1[i, i] = 1.0 - pm - pp
            B1[i[1:], i[1:] - 1] += pm[1:]
            B1[i[:-1], i[:-1] + 1] += pp[:-1]
            B1[0, 0] += pm[0]
            B1[-1, -1] += pp[-1]
        return np.linalg.matrix_power(B1, m)


def geometric_offsets(h: float, n: int, length: float) -> np.ndarray:
    """``n`` offsets ``h r, h (r + r^2), ...`` whose last is ``length``: cells growing by the factor ``r``
    from the width ``h`` of the cell before them (``r`` found by bisection; it may be below 1)."""
    powers = np.arange(1, n + 1)

    def end(r: float) -> float:
        return float(h * np.sum(r**powers))

    lo, hi = 1e-6, 2.0
    while end(hi) < length:
        hi *= 2.0
    for _ in range(200):  # bisection on an increasing function: 200 halvings reach float precision
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if end(mid) < length else (lo, mid)
    offsets = h * np.cumsum(hi**powers)
    offsets[-1] = length
    return offsets


# ----------------------------------------------------------------------------- the grid specification
@dataclass(frozen=True)
class GridSpec:
    """Sizes and ranges of the state and control grids (the stage count comes from the scenario)."""

    n_x: int = 25
    n_y: int = 25
    n_theta: int = 17
    xy_max: float = 1.2  # position-error half width (m)
    cluster_xy: float = 0.0  # 0 uniform; > 0 denser near zero error (see module docstring)
    cluster_theta: float = 0.0
    n_v: int = 11
    n_w: int = 11
    n_far: int = 0  # more position nodes on each side, beyond xy_max out to far_xy
    far_xy: float = 0.0  # outer half width (m) of the position axes; 0 without outer nodes

    def __post_init__(self):
        for name in ("n_x", "n_y", "n_theta", "n_v", "n_w"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 2:
                raise GridError(f"{name} must be an integer >= 2, got {v!r}")
            if v > MAX_NODES:
                raise GridError(f"{name} must be at most {MAX_NODES}, got {v!r}")
            object.__setattr__(self, name, int(v))
        for name in ("xy_max", "far_xy"):
            v = getattr(self, name)
            if isinstance(v, bool) or not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
                raise GridError(f"{name} must be a number of metres >= 0, got {v!r}")
            object.__setattr__(self, name, float(v))
        if not self.xy_max > 0:
            raise GridError(f"xy_max must be > 0 metres, got {self.xy_max!r}")
        n_far = self.n_far
        if isinstance(n_far, bool) or not isinstance(n_far, (int, np.integer)) or not 0 <= n_far <= MAX_NODES:
            raise GridError(f"n_far must be an integer in [0, {MAX_NODES}], got {n_far!r}")
        object.__setattr__(self, "n_far", int(n_far))
        if self.n_far and not self.far_xy > self.xy_max:
            raise GridError(f"far_xy must exceed xy_max ({self.xy_max:g} m) when n_far > 0, got {self.far_xy:g}")
        if self.far_xy and not self.n_far:
            raise GridError(f"far_xy = {self.far_xy:g} m needs n_far >= 1 outer nodes per side")
        for name in ("cluster_xy", "cluster_theta"):
            v = getattr(self, name)
            if not isinstance(v, (int, float)) or not 0.0 <= v < 1.0:
                raise GridError(f"{name} must be in [0, 1), got {v!r}")
            object.__setattr__(self, name, float(v))

    # -- axes --------------------------------------------------------------------
    @cached_property
    def x_axis(self) -> Axis:
        return Axis(self.n_x + 2 * self.n_far, self.xy_max, self.cluster_xy, n_far=self.n_far, far_width=self.far_xy)

    @cached_property
    def y_axis(self) -> Axis:
        return Axis(self.n_y + 2 * self.n_far, self.xy_max, self.cluster_xy, n_far=self.n_far, far_width=self.far_xy)

    @cached_property
    def theta_axis(self) -> Axis:
        return Axis(self.n_theta, math.pi, self.cluster_theta, periodic=True)

    @property
    def stage_shape(self) -> tuple[int, int, int]:
        return (self.n_theta, self.n_x + 2 * self.n_far, self.n_y + 2 * self.n_far)

    @property
    def n_controls(self) -> int:
        return self.n_v * self.n_w

    def controls(self, scenario: Scenario) -> np.ndarray:
        """The control grid ``(n_v * n_w, 2)``, ``w`` fastest."""
        return control_grid(scenario, self.n_v, self.n_w)

    # -- (de)serialisation -----------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        return {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> GridSpec:
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = set(d) - names
        if unknown:
            raise GridError(f"unknown grid key(s) {', '.join(sorted(unknown))}; known: {', '.join(sorted(names))}")
        return cls(**d)

    def replace(self, **changes) -> GridSpec:
        return dataclasses.replace(self, **changes)


def control_grid(scenario: Scenario, n_v: int, n_w: int) -> np.ndarray:
    """``n_v x n_w`` controls uniform over the scenario's bounds, ``(n_v * n_w, 2)``, ``w`` fastest."""
    lim = scenario.limits
    v = np.linspace(lim.v[0], lim.v[1], n_v)
    w = np.linspace(lim.w[0], lim.w[1], n_w)
    V, W = np.meshgrid(v, w, indexing="ij")
    return np.column_stack([V.ravel(), W.ravel()])


#: Named grids.  ``default``: 21 x 31 x 31 nodes a stage (2,018,100 states over 100 stages), 81
#: controls; the position axes are 25 nodes on +-1.2 m concentrated near zero error (spacing
#: 0.04 m at zero, 0.2 m at 1.2 m) and 3 outer nodes a side out to +-6 m, the default
#: workspace's size (so no error there is off the grid); heading spacing 0.15 rad at zero.
#: ``compact`` is the previous default (17 x 25 x 25, no outer nodes): with ``gamma = 0.95`` and
#: ``collision_model = "node"`` it reproduces the earlier policies.  ``course`` is the course
#: report's size (100 x 9 x 9 x 9 states, 10 x 10 controls: spacing 0.75 m over +-3 m); ``small``
#: is for tests.
PRESETS: dict[str, GridSpec] = {
    "default": GridSpec(
        n_x=25, n_y=25, n_theta=21, xy_max=1.2, cluster_xy=0.6, cluster_theta=0.5, n_v=9, n_w=9, n_far=3, far_xy=6.0
    ),
    "compact": GridSpec(n_x=25, n_y=25, n_theta=17, xy_max=1.2, cluster_xy=0.6, cluster_theta=0.5, n_v=11, n_w=11),
    "course": GridSpec(n_x=9, n_y=9, n_theta=9, xy_max=3.0, n_v=10, n_w=10),
    "small": GridSpec(n_x=15, n_y=15, n_theta=12, xy_max=1.2, cluster_xy=0.5, cluster_theta=0.4, n_v=6, n_w=7),
}


def preset(name: str) -> GridSpec:
    try:
        return PRESETS[name]
    except KeyError:
        raise GridError(f"unknown grid preset {name!r}; known: {', '.join(PRESETS)}") from None


# ----------------------------------------------------------------------------- interpolation
def interpolate(values: np.ndarray, axes: tuple[Axis, ...], points: np.ndarray) -> np.ndarray:
    """Multilinear interpolation of ``values`` (shape ``(a.n for a in axes)``) at ``points`` ``(..., d)``.

    Clamped on open axes, wrapped on periodic ones; exact on functions linear in each axis
    (inside the grid).
    """
    pts = np.asarray(points, dtype=float)
    d = len(axes)
    if pts.shape[-1] != d or values.shape != tuple(a.n for a in axes):
        raise GridError(f"interpolate: values {values.shape} / points {pts.shape} do not match {d} axes")
    batch = pts.shape[:-1]
    flat = pts.reshape(-1, d)
    locs = [a.locate(flat[:, i]) for i, a in enumerate(axes)]
    strides = np.array([int(np.prod(values.shape[i + 1 :])) for i in range(d)])
    vflat = values.reshape(-1)
    out = np.zeros(flat.shape[0])
    for corner in range(2**d):  # 2^d corners (8 for a stage), each vectorised over the points
        idx = np.zeros(flat.shape[0], dtype=np.int64)
        w = np.ones(flat.shape[0])
        for i, (lo, hi, f) in enumerate(locs):
            if (corner >> i) & 1:
                idx += hi * strides[i]
                w *= f
            else:
                idx += lo * strides[i]
                w *= 1.0 - f
        out += w * vflat[idx]
    return out.reshape(batch)
