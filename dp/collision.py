r"""The collision term of the grid MDP, evaluated analytically where the transitions' mean next positions land.

The grid MDP (``collision_model = "next"``) charges a transition for the position it leads to,
``p = m_xy + r_{t+1}`` (the mean next position in the world frame), with ``w ~ N(0, diag(s_x^2, s_y^2))`` the
position noise:

    F(p) = C_coll    * [clearance(p) < safety_margin]                          the margin, at the mean
         + C_contact * min(1, P_box(p) + sum_i P_i(p))                         leaving the free space

    P_i(p)   = P( ||p + w - c_i|| < r_i )                                      inside disc i
    P_box(p) = 1 - (Phi((x_max - p_x)/s_x) - Phi((x_min - p_x)/s_x)) (Phi((y_max - p_y)/s_y) - Phi((y_min - p_y)/s_y))

``clearance`` is :meth:`Scenario.clearance`.  The margin is the buffer the scenario asks every controller to keep;
like the CECs' constraint it applies to the planned (mean) position.  Leaving the free space is what a collision
is, priced with the noise the policy plans for.  Neither term depends on the error grid: an obstacle is as sharp
far from the reference, where the grid is coarse, as on the path.

Exactness
---------
*The union.*  A collision is the union of the events "inside disc i" and "outside the box".  Where the discs are
disjoint and inside the box these events are disjoint, and the probability of a union of disjoint events is the
sum of theirs: the sum is exact.  Where discs overlap (or one crosses the box's edge) the sum counts the overlap
twice, so it is an upper bound, above by the overlap's probability (and clipped at 1).

*A disc, isotropic noise* (``s_x = s_y = s``): ``(p + w - c) / s`` is a 2-D normal of unit covariance whose mean
has the norm ``d / s``, ``d = ||p - c||``, so its squared norm is non-central chi-square with 2 degrees of freedom
and non-centrality ``(d / s)^2``:

    P_i(p) = g_r(d) = ncx2_cdf((r / s)^2; 2, (d / s)^2),

a function of ``d`` alone.  It is tabulated once per distinct radius on ``d`` in ``[max(0, r - K s), r + K s]`` at
the spacing ``h = s / 256`` (:data:`TABLE_STEPS` a standard deviation) and interpolated linearly; the
interpolation's error is at most ``h^2 max|g''| / 8 <= 0.242 / (8 * 256^2) = 4.6e-7`` (``g`` is within the disc's
curvature of the normal tail ``Phi((r - d)/s)``, whose second derivative is at most ``phi(1)/s^2 = 0.242/s^2``).
Below the table ``g = 1`` to within ``exp(-K^2/2)``, above it ``g = 0``.

*A disc, anisotropic noise*: the exact one-dimensional integral over the disc's chords (``u = c - p``; the chord
at ``w_x = u_x + r sin(theta)`` has half length ``r cos(theta)``)

    P_i = int phi_x(u_x + r sin th) [Phi((u_y + r cos th)/s_y) - Phi((u_y - r cos th)/s_y)] r cos th dth,

over the ``th`` in ``[-pi/2, pi/2]`` where ``|u_x + r sin th| <= K s_x``, by composite 8-point Gauss-Legendre on
panels a fraction ``min(s_x, s_y) / r`` wide (the integrand is analytic in ``th``; its error is below 1e-10).  A
zero standard deviation on one axis leaves the other's normal probability of the chord; no noise at all, the
indicator ``[d < r]``.

*Truncation.*  Beyond ``K = 8`` standard deviations of a disc's edge ``P_i <= P(||w|| > K s_max) <= exp(-K^2/2) =
1.3e-14``, taken as 0, and beyond the margin the margin's indicator is 0: disc ``i`` is visited only for points
within its *reach* ``r_i + max(margin, K s_max)`` of its centre, and the box's term only within
``max(margin, K s_max)`` of its edges (or outside).

Spatial index
-------------
A uniform grid of buckets over the discs' reach squares, its cell side ``max(2 reach_max, sqrt(A / n))`` (``A``
the area the reach squares span, ``n`` the discs): about ``n`` cells at most whatever the workspace's area.  A
disc is listed (in increasing index) in each cell its reach square overlaps.  A point visits the discs of its own
cell; a stage's slab of grid points (a rectangle, one per heading node and speed) the discs of the cells it
overlaps, each checked against the rectangle.  No raster of the workspace: memory and build time grow with the
discs (and their distinct radii), and the work of a stage with the discs near the reference then.

Scheduled movers
----------------
A scenario's scheduled movers (:class:`mpc.agents.spec.Mover`: discs whose whole motion is given) are discs of the
same term that move: for the step from ``t_k`` to ``t_{k+1}`` the mean next position ``p`` is charged against each
mover's centre at ``t_{k+1}``, and the robot's mean midpoint ``q = (p_k + p) / 2`` against its centre at
``t_{k+1/2}`` (contact between the samples: a mover crossing the robot's segment), each with the margin's indicator
and the contact probability of a disc (the tables above, its radius among them):

    F_movers(p, q, k) = C_coll [min_j ||p - c_j(t_{k+1})|| - r_j < margin  or  the same of q at t_{k+1/2}]
                      + C_contact min(1, sum_j P_j(p; c_j(t_{k+1})) + P_j(q; c_j(t_{k+1/2})))

added to ``F`` (an upper bound of the union, as the discs' sum).  The movers' centres are tabled once at every
half step (:attr:`CollisionTerm.movers`, ``(H, n_movers, 6)`` rows of the discs' layout): over one period of ``2 P``
half steps where every mover repeats with the reference's period ``P`` (:func:`mover_period`; the GPI policy is
then periodic), else over four runs' length and more, and held at the table's end past it.  A mover is few discs
and has no index: each is checked at every point (its reach first).

The kernels are compiled (numba, :mod:`dp._numba`); the controllers' look-ahead (:mod:`dp.controller`,
:mod:`dp.rollout`) and the shield (:mod:`dp.safety`) call :func:`penalty_at` with :attr:`CollisionTerm.args` (and
:func:`mover_penalty` with :attr:`CollisionTerm.mover_args`), the grid MDP :meth:`CollisionTerm.stage`.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from scipy.special import chndtr

from mpc.scenario import Scenario

from ._numba import jit

#: noise standard deviations beyond a disc's edge (or the box's) where the contact probability is taken as 0
K_SIGMA = 8.0
#: table points per noise standard deviation (interpolation error <= 4.6e-7)
TABLE_STEPS = 256
_SQRT2 = math.sqrt(2.0)
_INV_SQRT_2PI = 1.0 / math.sqrt(2.0 * math.pi)
# 8-point Gauss-Legendre nodes and weights on [-1, 1]
_GL_X, _GL_W = np.polynomial.legendre.leggauss(8)
# the layout of CollisionTerm.params
P_BOX = 0  # x_min, x_max, y_min, y_max
P_MARGIN, P_CM, P_CC, P_SX, P_SY, P_BOX_REACH, P_H, P_GX, P_GY, P_CELL, P_NCX, P_NCY, P_MODE, P_MPERIOD = range(4, 18)
N_PARAMS = 18
#: a finite mover table covers this many runs' length (and MOVER_PAD steps more) before it holds its last row
MOVER_RUNS, MOVER_PAD = 4, 256
MODE_NONE, MODE_TABLE, MODE_QUADRATURE = 0.0, 1.0, 2.0
# the columns of CollisionTerm.discs
D_CX, D_CY, D_R, D_REACH, D_ROW, D_D0 = range(6)


# ----------------------------------------------------------------------------- compiled pieces
@jit
def _tail(z):
    """``P(N(0, 1) > z)``."""
    return 0.5 * math.erfc(z / _SQRT2)


@jit
def _inside(p, lo, hi, s):
    """``P(lo <= p + w <= hi)`` for ``w ~ N(0, s^2)`` (an indicator when ``s = 0``)."""
    if s > 0.0:
        return 1.0 - _tail((hi - p) / s) - _tail((p - lo) / s)
    return 1.0 if lo <= p <= hi else 0.0


@jit
def _box_out(inx, iny):
    """``P_box = 1 - P(inside in x) P(inside in y)`` (the module docstring; the noise is independent by axis)."""
    out = 1.0 - inx * iny
    return 0.0 if out < 0.0 else out


@jit
def _chord(u, h, s):
    """``P(w in [u - h, u + h])`` for ``w ~ N(0, s^2)``, ``s > 0``."""
    return _tail((u - h) / s) - _tail((u + h) / s)


@jit
def _disc_quadrature(ux, uy, r, sx, sy):
    """``P(w in disc(u, r))`` for ``w ~ N(0, diag(sx^2, sy^2))`` by the chord integral (module docstring)."""
    if sx == 0.0 and sy == 0.0:
        return 1.0 if ux * ux + uy * uy < r * r else 0.0
    if sx == 0.0:
        return _chord(uy, math.sqrt(r * r - ux * ux), sy) if abs(ux) < r else 0.0
    if sy == 0.0:
        return _chord(ux, math.sqrt(r * r - uy * uy), sx) if abs(uy) < r else 0.0
    lo = max((-K_SIGMA * sx - ux) / r, -1.0)
    hi = min((K_SIGMA * sx - ux) / r, 1.0)
    if lo >= hi:
        return 0.0
    ta, tb = math.asin(lo), math.asin(hi)
    n = int(math.ceil((tb - ta) * r / min(sx, sy)))
    n = 1 if n < 1 else (512 if n > 512 else n)
    width = (tb - ta) / n
    total = 0.0
    for k in range(n):
        a = ta + k * width
        for j in range(8):
            th = a + 0.5 * width * (1.0 + _GL_X[j])
            wx = ux + r * math.sin(th)
            half = r * math.cos(th)
            dens = math.exp(-0.5 * (wx / sx) ** 2) * _INV_SQRT_2PI / sx
            total += _GL_W[j] * dens * _chord(uy, half, sy) * half
    return total * 0.5 * width


@jit
def _disc_prob(dx, dy, d, i, P, discs, tables):
    """``P_i`` at the offset ``(dx, dy) = p - c_i`` (``d`` its norm)."""
    mode = P[P_MODE]
    if mode == MODE_TABLE:
        row = int(discs[i, D_ROW])
        s = (d - discs[i, D_D0]) / P[P_H]
        if s <= 0.0:
            return tables[row, 0]
        j = int(s)
        if j >= tables.shape[1] - 1:
            return 0.0
        f = s - j
        return tables[row, j] + f * (tables[row, j + 1] - tables[row, j])
    if mode == MODE_NONE:
        return 1.0 if d < discs[i, D_R] else 0.0
    return _disc_quadrature(-dx, -dy, discs[i, D_R], P[P_SX], P[P_SY])


@jit
def _box_distance(px, py, P):
    """Signed distance to the box's boundary (positive inside), as the minimum of the two axes' distances."""
    return min(min(px - P[P_BOX], P[P_BOX + 1] - px), min(py - P[P_BOX + 2], P[P_BOX + 3] - py))


@jit
def _cell_index(v, origin, size, n):
    c = int(math.floor((v - origin) / size))
    return 0 if c < 0 else (n - 1 if c > n - 1 else c)


@jit
def penalty_at(px, py, P, discs, tables, cell_start, cell_items):
    """``F(p)`` at one world position (the module docstring), with the arrays of :attr:`CollisionTerm.args`."""
    margin = P[P_MARGIN]
    bd = _box_distance(px, py, P)
    near = bd < margin
    contact = 0.0
    if bd < P[P_BOX_REACH]:
        inx = _inside(px, P[P_BOX], P[P_BOX + 1], P[P_SX])
        contact = _box_out(inx, _inside(py, P[P_BOX + 2], P[P_BOX + 3], P[P_SY]))
    if discs.shape[0] > 0:
        ncy = int(P[P_NCY])
        cx = _cell_index(px, P[P_GX], P[P_CELL], int(P[P_NCX]))
        cy = _cell_index(py, P[P_GY], P[P_CELL], ncy)
        cell = cx * ncy + cy
        for k in range(cell_start[cell], cell_start[cell + 1]):
            hit, p = _point_disc(px, py, cell_items[k], P, discs, tables, margin)
            near = near or hit
            contact += p
    if contact > 1.0:
        contact = 1.0
    return (P[P_CM] if near else 0.0) + P[P_CC] * contact


@jit
def _point_disc(px, py, i, P, D, tables, margin):
    """Disc ``D[i]`` against the point ``(px, py)``: whether the point is within ``margin`` of its edge (inside its
    reach), and its contact probability there (0 beyond its reach)."""
    dx = px - D[i, D_CX]
    dy = py - D[i, D_CY]
    d = math.sqrt(dx * dx + dy * dy)
    if d < D[i, D_REACH]:
        return d - D[i, D_R] < margin, _disc_prob(dx, dy, d, i, P, D, tables)
    return False, 0.0


@jit
def _mover_row(h, P, n_h):
    """The mover table's row of half step ``h``: modulo its period, else held at its last row."""
    per = int(P[P_MPERIOD])
    if per > 0:
        return h % per
    return h if h < n_h else n_h - 1


@jit
def mover_penalty(px, py, qx, qy, k, P, MV, tables):
    """``F_movers`` of the step ``k -> k+1`` (module docstring): the mean next position ``(px, py)`` against the
    movers at ``t_{k+1}``, the midpoint ``(qx, qy)`` at ``t_{k+1/2}``; ``MV`` is :attr:`CollisionTerm.movers`."""
    m = MV.shape[1]
    if m == 0:
        return 0.0
    n_h = MV.shape[0]
    E = MV[_mover_row(2 * k + 2, P, n_h)]
    M = MV[_mover_row(2 * k + 1, P, n_h)]
    margin = P[P_MARGIN]
    near = False
    contact = 0.0
    for i in range(m):
        for j in range(2):
            hit, p = _point_disc(px if j == 0 else qx, py if j == 0 else qy, i, P, E if j == 0 else M, tables, margin)
            near = near or hit
            contact += p
    if contact > 1.0:
        contact = 1.0
    return (P[P_CM] if near else 0.0) + P[P_CC] * contact


@jit
def _mover_points(PX, PY, QX, QY, k, P, MV, tables, out):
    for j in range(PX.shape[0]):
        out[j] = mover_penalty(PX[j], PY[j], QX[j], QY[j], k, P, MV, tables)


@jit
def _mover_slab(xs, ys, ox, oy, D, P, tables, contact, near, box):
    """Every mover of ``D`` on the slab ``(xs + ox) x (ys + oy)``: its terms added into ``contact`` and ``near``, the
    rectangle of nodes touched widened in ``box`` (``[ix0, ix1, iy0, iy1]``)."""
    for i in range(D.shape[0]):
        a, b, c, e = _disc_on_slab(xs, ys, ox, oy, i, D, P, tables, contact, near)
        if a < b and c < e:
            box[0], box[1], box[2], box[3] = min(box[0], a), max(box[1], b), min(box[2], c), max(box[3], e)


@jit
def _disc_on_slab(xs, ys, ox, oy, i, D, P, tables, contact, near):
    """Disc ``D[i]``'s term on the slab ``(xs + ox) x (ys + oy)`` added into ``contact`` and ``near`` within its
    reach; returns the index rectangle ``(ix0, ix1, iy0, iy1)`` it spans (empty where it misses the slab)."""
    margin = P[P_MARGIN]
    cx, cy, r, reach = D[i, D_CX], D[i, D_CY], D[i, D_R], D[i, D_REACH]
    a, b = np.searchsorted(xs, cx - reach - ox), np.searchsorted(xs, cx + reach - ox)
    c, e = np.searchsorted(ys, cy - reach - oy), np.searchsorted(ys, cy + reach - oy)
    for ix in range(a, b):
        dx = (xs[ix] + ox) - cx
        for iy in range(c, e):
            dy = (ys[iy] + oy) - cy
            d = math.sqrt(dx * dx + dy * dy)
            if d < reach:
                if d - r < margin:
                    near[ix, iy] = True
                contact[ix, iy] += _disc_prob(dx, dy, d, i, P, D, tables)
    return a, b, c, e


@jit
def _mover_stage(xs, ys, shx, shy, mhx, mhy, k, P, MV, tables, out):
    """``F_movers`` of step ``k`` added into every slab ``out[a, b]`` (end offsets ``sh``, midpoint offsets ``mh``)."""
    n_a, n_b = shx.shape
    nx, ny = xs.shape[0], ys.shape[0]
    n_h = MV.shape[0]
    E = MV[_mover_row(2 * k + 2, P, n_h)]
    M = MV[_mover_row(2 * k + 1, P, n_h)]
    contact = np.zeros((nx, ny))
    near = np.zeros((nx, ny), dtype=np.bool_)
    box = np.empty(4, dtype=np.int64)
    cm, cc = P[P_CM], P[P_CC]
    for a in range(n_a):
        for b in range(n_b):
            box[0], box[1], box[2], box[3] = nx, 0, ny, 0
            _mover_slab(xs, ys, shx[a, b], shy[a, b], E, P, tables, contact, near, box)
            _mover_slab(xs, ys, mhx[a, b], mhy[a, b], M, P, tables, contact, near, box)
            for ix in range(box[0], box[1]):
                o, c_row, n_row = out[a, b, ix], contact[ix], near[ix]
                for iy in range(box[2], box[3]):
                    c = c_row[iy]
                    o[iy] += (cm if n_row[iy] else 0.0) + cc * (c if c < 1.0 else 1.0)
                    c_row[iy] = 0.0
                    n_row[iy] = False


@jit
def _penalty_points(X, Y, P, discs, tables, cell_start, cell_items, out):
    for j in range(X.shape[0]):
        out[j] = penalty_at(X[j], Y[j], P, discs, tables, cell_start, cell_items)


@jit
def _candidates(x0, x1, y0, y1, P, discs, cell_start, cell_items, mark, stamp, cand):
    """The discs whose reach meets the rectangle ``[x0, x1] x [y0, y1]``, in increasing index, into ``cand``;
    returns how many.  ``mark`` (one per disc) remembers the last ``stamp`` that listed it."""
    ncx, ncy, size = int(P[P_NCX]), int(P[P_NCY]), P[P_CELL]
    a, b = _cell_index(x0, P[P_GX], size, ncx), _cell_index(x1, P[P_GX], size, ncx)
    c, e = _cell_index(y0, P[P_GY], size, ncy), _cell_index(y1, P[P_GY], size, ncy)
    m = 0
    for gx in range(a, b + 1):
        for gy in range(c, e + 1):
            cell = gx * ncy + gy
            for k in range(cell_start[cell], cell_start[cell + 1]):
                i = cell_items[k]
                if mark[i] == stamp:
                    continue
                mark[i] = stamp
                qx = min(max(discs[i, D_CX], x0), x1) - discs[i, D_CX]  # nearest point of the rectangle
                qy = min(max(discs[i, D_CY], y0), y1) - discs[i, D_CY]
                if qx * qx + qy * qy < discs[i, D_REACH] ** 2:
                    cand[m] = i
                    m += 1
    cand[:m] = np.sort(cand[:m])
    return m


@jit
def _slab(xs, ys, sx_, sy_, P, discs, tables, cand, m, contact, near, gx, gy, inx, iny):
    """The box's and the ``m`` candidate discs' terms on the slab ``(xs + sx_) x (ys + sy_)`` into ``contact``
    and ``near`` (both set here; ``gx .. iny`` are scratch of the axes' lengths)."""
    nx, ny = xs.shape[0], ys.shape[0]
    margin, reach_box = P[P_MARGIN], P[P_BOX_REACH]
    xmin, xmax, ymin, ymax, sx, sy = P[P_BOX], P[P_BOX + 1], P[P_BOX + 2], P[P_BOX + 3], P[P_SX], P[P_SY]
    for ix in range(nx):  # the box's distance and P_box separate by axis: once per node
        px = xs[ix] + sx_
        gx[ix] = min(px - xmin, xmax - px)
        inx[ix] = _inside(px, xmin, xmax, sx)
    for iy in range(ny):
        py = ys[iy] + sy_
        gy[iy] = min(py - ymin, ymax - py)
        iny[iy] = _inside(py, ymin, ymax, sy)
    for ix in range(nx):
        c_row, n_row, g, f = contact[ix], near[ix], gx[ix], inx[ix]
        for iy in range(ny):
            bd = min(g, gy[iy])
            n_row[iy] = bd < margin
            c_row[iy] = _box_out(f, iny[iy]) if bd < reach_box else 0.0
    for k in range(m):
        _disc_on_slab(xs, ys, sx_, sy_, cand[k], discs, P, tables, contact, near)


@jit
def _stage_penalty(xs, ys, shx, shy, P, discs, tables, cell_start, cell_items, out):
    """``F`` on every slab ``(xs + shx[a, b]) x (ys + shy[a, b])`` into ``out[a, b]`` (float32)."""
    n_a, n_b = shx.shape
    nx, ny = xs.shape[0], ys.shape[0]
    contact = np.zeros((nx, ny))
    near = np.zeros((nx, ny), dtype=np.bool_)
    gx, gy, inx, iny = np.empty(nx), np.empty(ny), np.empty(nx), np.empty(ny)
    n = discs.shape[0]
    mark = np.full(n, -1, dtype=np.int64)
    cand = np.empty(n, dtype=np.int64)
    cm, cc = P[P_CM], P[P_CC]
    for a in range(n_a):
        for b in range(n_b):
            sx_, sy_ = shx[a, b], shy[a, b]
            m = 0
            if n > 0:
                stamp = a * n_b + b
                m = _candidates(
                    xs[0] + sx_, xs[nx - 1] + sx_, ys[0] + sy_, ys[ny - 1] + sy_, P, discs, cell_start, cell_items,
                    mark, stamp, cand,
                )  # fmt: skip
            _slab(xs, ys, sx_, sy_, P, discs, tables, cand, m, contact, near, gx, gy, inx, iny)
            for ix in range(nx):
                o, c_row, n_row = out[a, b, ix], contact[ix], near[ix]
                for iy in range(ny):
                    c = c_row[iy]
                    o[iy] = (cm if n_row[iy] else 0.0) + cc * (c if c < 1.0 else 1.0)


# ----------------------------------------------------------------------------- the term
def mover_period(scenario: Scenario) -> int:
    """``P`` where the reference repeats every ``P`` steps and every scheduled mover repeats with it (its centre at
    each half step of one period is its centre a period later), else 0; the reference's period (0: none) where
    the scenario has no movers."""
    P = int(getattr(scenario.reference, "period_steps", 0) or 0)
    if not P or not scenario.agents:
        return P
    t = 0.5 * scenario.dt * np.arange(2 * P + 1)
    for mover in scenario.agents:
        a, b = mover.position(t, scenario.dt), mover.position(t + P * scenario.dt, scenario.dt)
        if not np.allclose(a, b, rtol=0.0, atol=1e-9):
            return 0
    return P


def disc_table(radius: float, sigma: float) -> tuple[float, np.ndarray]:
    """``(d0, g)``: ``g_r(d) = P(||N(d e_1, sigma^2 I)|| < r)`` on ``d = d0 + j sigma / TABLE_STEPS`` up to
    ``r + K sigma`` (the non-central chi-square distribution of the module docstring)."""
    d0 = max(0.0, radius - K_SIGMA * sigma)
    h = sigma / TABLE_STEPS
    d = d0 + h * np.arange(int(math.ceil((radius + K_SIGMA * sigma - d0) / h)) + 2)
    return d0, chndtr((radius / sigma) ** 2, 2.0, (d / sigma) ** 2)


class CollisionTerm:
    """``F(p)`` of the module docstring for one scenario and pair of penalties: the discs, their tables and
    their spatial index.

    Parameters
    ----------
    scenario : Scenario
        Its workspace, discs, safety margin and position noise.
    margin_penalty : float
        ``C_coll``, charged where the mean position is within the safety margin.
    contact_penalty : float
        ``C_contact``, times the probability of leaving the free space.
    """

    def __init__(self, scenario: Scenario, margin_penalty: float, contact_penalty: float):
        sx, sy = (float(s) for s in scenario.noise.std[:2])
        margin = float(scenario.safety_margin)
        smax = max(sx, sy)
        reach_pad = max(margin, K_SIGMA * smax) + 1e-9
        centres, radii = scenario.obstacle_centers, scenario.obstacle_radii
        n = len(radii)
        mover_radii = np.array([a.radius for a in scenario.agents], dtype=float)
        if smax == 0.0:
            mode = MODE_NONE
        elif sx == sy:
            mode = MODE_TABLE
        else:
            mode = MODE_QUADRATURE
        discs = np.zeros((n, 6))
        discs[:, D_CX], discs[:, D_CY], discs[:, D_R] = centres[:, 0], centres[:, 1], radii
        discs[:, D_REACH] = radii + reach_pad
        tables = np.zeros((1, 2))
        movers = np.zeros((len(mover_radii), 6))
        movers[:, D_R], movers[:, D_REACH] = mover_radii, mover_radii + reach_pad
        if mode == MODE_TABLE and n + len(mover_radii):
            unique, row = np.unique(np.concatenate([radii, mover_radii]), return_inverse=True)
            made = [disc_table(float(r), sx) for r in unique]
            tables = np.zeros((len(made), max(len(g) for _, g in made)))
            for j, (_, g) in enumerate(made):
                tables[j, : len(g)] = g
            for rows, which in ((discs, row[:n]), (movers, row[n:])):
                rows[:, D_ROW] = which
                rows[:, D_D0] = [made[int(i)][0] for i in which]
        origin, size, shape, cell_start, cell_items = _bucket_index(discs)
        params = np.zeros(N_PARAMS)
        params[P_BOX : P_BOX + 4] = scenario.limits.workspace
        params[[P_MARGIN, P_CM, P_CC, P_SX, P_SY]] = margin, margin_penalty, contact_penalty, sx, sy
        params[[P_BOX_REACH, P_H, P_GX, P_GY, P_CELL]] = reach_pad, sx / TABLE_STEPS, origin[0], origin[1], size
        params[[P_NCX, P_NCY, P_MODE]] = shape[0], shape[1], mode
        self.params, self.discs, self.tables = params, discs, np.ascontiguousarray(tables)
        self.n_movers = len(mover_radii)
        self.movers = self._mover_table(scenario, movers)
        self.cell_start, self.cell_items = cell_start, cell_items
        self.mode = {MODE_NONE: "no noise", MODE_TABLE: "table", MODE_QUADRATURE: "quadrature"}[mode]

    def _mover_table(self, scenario: Scenario, rows: np.ndarray) -> np.ndarray:
        """The movers' rows at every half step (module docstring), ``(H, n_movers, 6)``; sets the period."""
        if not len(rows):
            return np.zeros((1, 0, 6))
        period = mover_period(scenario)
        self.params[P_MPERIOD] = 2 * period
        H = 2 * period if period else 2 * (MOVER_RUNS * scenario.steps + MOVER_PAD) + 2
        times = 0.5 * scenario.dt * np.arange(H)
        table = np.repeat(rows[None], H, axis=0)
        table[..., :2] = np.stack([m.position(times, scenario.dt) for m in scenario.agents], axis=1)
        return np.ascontiguousarray(table)

    @property
    def mover_args(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The arrays :func:`mover_penalty` takes after the step: ``(params, movers, tables)``."""
        return self.params, self.movers, self.tables

    def movers_at(self, k: int, end_x, end_y, mid_x, mid_y) -> np.ndarray:
        """``F_movers`` of the step ``k -> k+1`` at mean next positions and midpoints (:func:`mover_penalty` at each;
        zeros without movers).

        Parameters
        ----------
        k : int
            The step.
        end_x, end_y, mid_x, mid_y : array_like
            The mean next positions and the segments' midpoints (metres), broadcasting together.

        Returns
        -------
        numpy.ndarray
            ``F_movers``, float64, of the broadcast shape.
        """
        arrays = np.broadcast_arrays(*(np.asarray(a, dtype=float) for a in (end_x, end_y, mid_x, mid_y)))
        out = np.zeros(arrays[0].size)
        if self.n_movers:
            flat = [np.ascontiguousarray(a).reshape(-1) for a in arrays]
            _mover_points(*flat, int(k), *self.mover_args, out)
        return out.reshape(arrays[0].shape)

    def mover_stage(
        self, k: int, xs: np.ndarray, ys: np.ndarray, end: np.ndarray, mid: np.ndarray, out: np.ndarray
    ) -> np.ndarray:
        """``F_movers`` of step ``k`` added into :meth:`stage`'s ``out`` (``end``, ``mid``: ``(a, b, 2)`` the slabs'
        offsets of the mean next position and of the midpoint); ``out`` unchanged without movers."""
        if self.n_movers:
            xs, ys = np.ascontiguousarray(xs, dtype=float), np.ascontiguousarray(ys, dtype=float)
            e, m = np.asarray(end, dtype=float), np.asarray(mid, dtype=float)
            parts = [np.ascontiguousarray(a[..., i]) for a in (e, m) for i in (0, 1)]
            _mover_stage(xs, ys, *parts, int(k), *self.mover_args, out)
        return out

    @property
    def args(self) -> tuple[np.ndarray, ...]:
        """The arrays :func:`penalty_at` takes after the position: ``(params, discs, tables, cell_start,
        cell_items)``."""
        return self.params, self.discs, self.tables, self.cell_start, self.cell_items

    def __call__(self, x, y) -> np.ndarray:
        """``F`` at world positions (:func:`penalty_at` at each).

        Parameters
        ----------
        x, y : array_like
            Coordinates that broadcast together (metres).

        Returns
        -------
        numpy.ndarray
            ``F``, float64, of the broadcast shape.
        """
        X, Y = np.broadcast_arrays(np.asarray(x, dtype=float), np.asarray(y, dtype=float))
        out = np.empty(X.size)
        _penalty_points(np.ascontiguousarray(X).reshape(-1), np.ascontiguousarray(Y).reshape(-1), *self.args, out)
        return out.reshape(X.shape)

    def stage(self, xs: np.ndarray, ys: np.ndarray, shift: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
        """``F`` on the tensor grids ``(xs + shift[i, j, 0]) x (ys + shift[i, j, 1])``: one slab a shift.

        Parameters
        ----------
        xs, ys : numpy.ndarray
            ``(n_x,)`` and ``(n_y,)``, increasing (a stage's position nodes).
        shift : numpy.ndarray
            ``(a, b, 2)``: each slab's offset (the mean displacement plus the next reference).
        out : numpy.ndarray, optional
            ``(a, b, n_x, n_y)`` float32 to write into.

        Returns
        -------
        numpy.ndarray
            ``(a, b, n_x, n_y)`` float32; the same numbers as :meth:`__call__` at the slabs' points, rounded.
        """
        shift = np.asarray(shift, dtype=float)
        a, b = shift.shape[:2]
        if out is None:
            out = np.empty((a, b, len(xs), len(ys)), dtype=np.float32)
        xs, ys = np.ascontiguousarray(xs, dtype=float), np.ascontiguousarray(ys, dtype=float)
        sx, sy = np.ascontiguousarray(shift[..., 0]), np.ascontiguousarray(shift[..., 1])
        _stage_penalty(xs, ys, sx, sy, *self.args, out)
        return out

    def describe(self) -> dict[str, Any]:
        """Sizes: discs, distinct radii (tables), buckets, and the bytes the term holds."""
        nbytes = sum(a.nbytes for a in self.args)
        cells = int(self.params[P_NCX] * self.params[P_NCY])
        return {
            "discs": len(self.discs),
            "tables": len(self.tables),
            "cells": cells,
            "mode": self.mode,
            "bytes": nbytes,
        }


def _bucket_index(discs: np.ndarray) -> tuple[np.ndarray, float, tuple[int, int], np.ndarray, np.ndarray]:
    """``(origin, cell side, (n_x, n_y) cells, cell_start, cell_items)``: each disc listed in the cells its reach
    square overlaps (CSR over cells ``i_x n_y + i_y``, each list in increasing disc index)."""
    n = len(discs)
    if n == 0:
        return np.zeros(2), 1.0, (1, 1), np.zeros(2, dtype=np.int64), np.zeros(0, dtype=np.int64)
    c, reach = discs[:, :2], discs[:, D_REACH]
    lo, hi = (c - reach[:, None]).min(axis=0), (c + reach[:, None]).max(axis=0)
    area = float(np.prod(hi - lo))
    size = max(2.0 * float(reach.max()), math.sqrt(area / n))
    shape = tuple(int(max(1, math.ceil(s / size))) for s in (hi - lo))
    first = np.clip(np.floor((c - reach[:, None] - lo) / size).astype(np.int64), 0, np.array(shape) - 1)
    last = np.clip(np.floor((c + reach[:, None] - lo) / size).astype(np.int64), 0, np.array(shape) - 1)
    cells, items = [], []
    for i in range(n):  # a loop over the discs (not states), each over the few cells its reach square covers
        gx, gy = np.meshgrid(np.arange(first[i, 0], last[i, 0] + 1), np.arange(first[i, 1], last[i, 1] + 1))
        cells.append((gx * shape[1] + gy).ravel())
        items.append(np.full(gx.size, i))
    cell, item = np.concatenate(cells), np.concatenate(items)
    order = np.lexsort((item, cell))
    cell, item = cell[order], item[order]
    start = np.zeros(shape[0] * shape[1] + 1, dtype=np.int64)
    np.add.at(start, cell + 1, 1)
    return lo, size, (shape[0], shape[1]), np.cumsum(start), item.astype(np.int64)
