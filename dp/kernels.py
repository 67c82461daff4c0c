r"""The grid MDP's Bellman updates as compiled kernels over one stage's contiguous arrays.

One stage's backup (:mod:`dp.model`'s "Structure") is, for every heading node ``i``, speed ``v`` and turn rate
``w``, the heading interpolation of the blurred next value ``W = B V_{t+1}``, then the position interpolation
along ``x`` and ``y`` at the mean next error, the costs and the minimum over the controls:

    W_th[i, w]      = W[lo_th] + f_th (W[lo_th + 1] - W[lo_th])                    (lo, f of m_theta(t, i, w))
    A[i, v, w, x, :] = a_lo(i, v, x) W_th[i, w, lo_x, :] + a_hi(i, v, x) W_th[i, w, lo_x + 1, :]
    Q[i, v, w, x, y] = b_lo(i, v, y) A[..., lo_y] + b_hi(i, v, y) A[..., lo_y + 1]
                       + (l(0, u) + C_exit excess_x) + (C_exit excess_y + F)
    V_t[i, x, y]     = min_{v, w} Q + (l(e, 0) + K),   pi_t = the first minimiser in the order v n_w + w

with ``a_lo = gamma (1 - f_x)``, ``a_hi = gamma f_x``, ``b_lo = 1 - f_y``, ``b_hi = f_y`` (the dense interpolation
matrices' only two entries a row).  Two multiplies and an add an entry per axis instead of a dense product over the
axis (31 multiplies), and ``Q`` is never stored: each ``(i, v, w)`` slab is reduced into the running minimum at
once, so a stage's working set is a few slabs of ``n_x n_y`` (kilobytes, in cache) instead of the
``n_th n_v n_x n_w n_y`` block (6.5 MB in float32 on the default grid) the dense form writes and reads back.

:func:`risk_backup` is the same loop for the failure probability of :mod:`dp.safety`
(``Q = p + (1 - p) A``, the minimum over ``w`` first because ``p`` does not depend on it), and
:func:`evaluate_policy` the fixed policy's update (the 8 corners of one control a node).  Each works on the
heading nodes ``[i0, i1)``, so that :class:`StageThreads` runs a stage on several threads (the kernels release
the GIL); every node's numbers are the same whatever the split.
"""

from __future__ import annotations

import os
from concurrent.futures import ThreadPoolExecutor

import numpy as np

from ._numba import jit


@jit
def _heading_slab(W, th_lo, th_f, i, Wth):
    """``Wth[w] = W[lo] + f (W[lo + 1 mod n_th] - W[lo])`` for heading node ``i`` and every turn rate ``w``."""
    n_th, nx, ny = W.shape
    for w in range(th_lo.shape[1]):
        lo = th_lo[i, w]
        hi = lo + 1 if lo + 1 < n_th else 0
        f = th_f[i, w]
        for x in range(nx):
            a, b, out = W[lo, x], W[hi, x], Wth[w, x]  # rows: contiguous loops the compiler vectorises
            for y in range(ny):
                out[y] = a[y] + f * (b[y] - a[y])


@jit
def _interpolate_slab(Wth_w, x_lo, x_a0, x_a1, y_lo, y_b0, y_b1, Ax, Q):
    """``Q[x, y] = b0[y] Ax[x, lo_y] + b1[y] Ax[x, lo_y + 1]``, ``Ax[x] = a0[x] Wth_w[lo_x] + a1[x] Wth_w[lo_x + 1]``:
    one heading-interpolated slab at the mean next errors of one heading node and speed (rows ``x``, ``y``)."""
    nx, ny = Ax.shape
    one = np.uint64(1)
    for x in range(nx):
        lo = x_lo[x]
        a0, a1, r0, r1, out = x_a0[x], x_a1[x], Wth_w[lo], Wth_w[lo + 1], Ax[x]
        for y in range(ny):
            out[y] = a0 * r0[y] + a1 * r1[y]
    for x in range(nx):
        row, out = Ax[x], Q[x]
        for y in range(ny):
            lo = np.uint64(y_lo[y])  # unsigned: no negative-index check, which would stop the vectoriser
            out[y] = y_b0[y] * row[lo] + y_b1[y] * row[lo + one]


@jit
def _scratch(W, n_w):
    """A kernel's working slabs: the heading-interpolated ``W`` of every turn rate, the running minimum and its
    control, the ``x``-interpolated slab and the interpolated one (``n_x n_y`` each)."""
    n_th, nx, ny = W.shape
    Wth = np.empty((n_w, nx, ny), dtype=W.dtype)
    best = np.empty((nx, ny), dtype=W.dtype)
    arg = np.zeros((nx, ny), dtype=np.int32)
    return Wth, best, arg, np.empty((nx, ny), dtype=W.dtype), np.empty((nx, ny), dtype=W.dtype)


@jit
def backup(i0, i1, W, th_lo, th_f, x_lo, x_a0, x_a1, y_lo, y_b0, y_b1, ctrl, exit_x, exit_y, coll, const, out_v, out_a):
    """The Bellman backup (module docstring) of heading nodes ``[i0, i1)`` into ``out_v`` and ``out_a``.

    ``W`` ``(n_th, n_x, n_y)``; ``th_lo``, ``th_f`` ``(n_th, n_w)``; ``x_lo``, ``x_a0``, ``x_a1`` ``(n_th, n_v, n_x)``;
    ``y_*`` ``(n_th, n_v, n_y)``; ``ctrl`` ``(n_v, n_w)`` and ``exit_x`` ``(n_th, n_v, n_x)`` float64 (``l(0, u)`` and
    ``C_exit excess_x``, summed in float64 and rounded to ``W``'s type); ``exit_y`` ``(n_th, n_v, n_y)``; ``coll``
    ``(n_th, n_v, n_x, n_y)`` (``F``; shape ``(0, 0, 0, 0)`` for none); ``const`` ``(n_th, n_x, n_y)``.
    """
    n_th, nx, ny = W.shape
    n_v, n_w = x_lo.shape[1], th_lo.shape[1]
    has_coll = coll.shape[0] > 0
    Wth, best, arg, Ax, Q = _scratch(W, n_w)
    cy = np.empty((nx, ny), dtype=W.dtype)
    cxs = np.empty(nx, dtype=W.dtype)
    for i in range(i0, i1):
        _heading_slab(W, th_lo, th_f, i, Wth)
        best[:, :] = np.inf
        for v in range(n_v):
            ey = exit_y[i, v]
            for x in range(nx):
                row = cy[x]
                if has_coll:
                    c = coll[i, v, x]
                    for y in range(ny):
                        row[y] = ey[y] + c[y]
                else:
                    for y in range(ny):
                        row[y] = ey[y]
            for w in range(n_w):
                a = np.int32(v * n_w + w)
                for x in range(nx):
                    cxs[x] = ctrl[v, w] + exit_x[i, v, x]  # rounded to W's type once
                _interpolate_slab(Wth[w], x_lo[i, v], x_a0[i, v], x_a1[i, v], y_lo[i, v], y_b0[i, v], y_b1[i, v], Ax, Q)
                for x in range(nx):  # the running minimum, branch-free (first minimiser kept)
                    q_row, c_row, b_row, a_row, cx = Q[x], cy[x], best[x], arg[x], cxs[x]
                    for y in range(ny):
                        q = (q_row[y] + cx) + c_row[y]
                        m = q < b_row[y]
                        b_row[y] = q if m else b_row[y]
                        a_row[y] = a if m else a_row[y]
        for x in range(nx):
            for y in range(ny):
                out_v[i, x, y] = best[x, y] + const[i, x, y]
                out_a[i, x, y] = arg[x, y]


@jit
def risk_backup(i0, i1, W, th_lo, th_f, x_lo, x_a0, x_a1, y_lo, y_b0, y_b1, p_fail, out_v, out_a):
    """:mod:`dp.safety`'s backup of heading nodes ``[i0, i1)``: ``F = min_v p + (1 - p) min_w A`` (``A`` the
    interpolated ``gamma B F_{t+1}``, ``p = p_fail`` ``(n_th, n_v, n_x, n_y)``), capped at 1, and the safest control
    ``v n_w + w`` (the turn rate of the least ``A`` at the chosen speed)."""
    n_th, nx, ny = W.shape
    n_v, n_w = x_lo.shape[1], th_lo.shape[1]
    Wth, best, arg, Ax, Q = _scratch(W, n_w)
    amin = np.empty((nx, ny), dtype=W.dtype)
    iw = np.zeros((nx, ny), dtype=np.int32)
    for i in range(i0, i1):
        _heading_slab(W, th_lo, th_f, i, Wth)
        best[:, :] = np.inf
        for v in range(n_v):
            amin[:, :] = np.inf
            for w in range(n_w):
                ww = np.int32(w)
                _interpolate_slab(Wth[w], x_lo[i, v], x_a0[i, v], x_a1[i, v], y_lo[i, v], y_b0[i, v], y_b1[i, v], Ax, Q)
                for x in range(nx):
                    q_row, m_row, i_row = Q[x], amin[x], iw[x]
                    for y in range(ny):
                        m = q_row[y] < m_row[y]
                        m_row[y] = q_row[y] if m else m_row[y]
                        i_row[y] = ww if m else i_row[y]
            av = np.int32(v * n_w)
            for x in range(nx):
                p_row, m_row, i_row, b_row, a_row = p_fail[i, v, x], amin[x], iw[x], best[x], arg[x]
                for y in range(ny):
                    p = p_row[y]
                    q = m_row[y] * (1 - p) + p
                    m = q < b_row[y]
                    b_row[y] = q if m else b_row[y]
                    a_row[y] = av + i_row[y] if m else a_row[y]
        for x in range(nx):
            for y in range(ny):
                out_v[i, x, y] = best[x, y] if best[x, y] < 1 else 1
                out_a[i, x, y] = arg[x, y]


@jit
def evaluate_policy(
    i0, i1, W, pol_v, pol_w, th_lo, th_f, x_lo, x_f, y_lo, y_f, gamma, ctrl, exit_x, exit_y, coll, const, out
):
    """The fixed policy's update of heading nodes ``[i0, i1)`` into ``out`` (its speed and turn-rate indices
    ``pol_v``, ``pol_w`` ``(n_th, n_x, n_y)``): its cost plus
    ``gamma`` times the trilinear interpolation of ``W`` at its mean next error (the 8 corners: heading bit 2, x bit
    1, y bit 0; summed in float64)."""
    n_th, nx, ny = W.shape
    has_coll = coll.shape[0] > 0
    for i in range(i0, i1):
        for x in range(nx):
            for y in range(ny):
                v, w = np.uint64(pol_v[i, x, y]), np.uint64(pol_w[i, x, y])
                t0 = np.uint64(th_lo[i, w])
                t1 = t0 + np.uint64(1) if t0 + 1 < n_th else np.uint64(0)
                ft, fx, fy = th_f[i, w], x_f[i, v, x], y_f[i, v, y]
                x0, y0 = np.uint64(x_lo[i, v, x]), np.uint64(y_lo[i, v, y])
                x1, y1 = x0 + np.uint64(1), y0 + np.uint64(1)
                gt, gx, gy = 1.0 - ft, 1.0 - fx, 1.0 - fy
                acc = gt * (
                    gx * (gy * W[t0, x0, y0] + fy * W[t0, x0, y1]) + fx * (gy * W[t0, x1, y0] + fy * W[t0, x1, y1])
                )
                acc += ft * (
                    gx * (gy * W[t1, x0, y0] + fy * W[t1, x0, y1]) + fx * (gy * W[t1, x1, y0] + fy * W[t1, x1, y1])
                )
                cost = ctrl[v, w] + exit_x[i, v, x] + exit_y[i, v, y] + (coll[i, v, x, y] if has_coll else 0.0)
                out[i, x, y] = gamma * acc + (cost + const[i, x, y])


def default_threads() -> int:
    """Threads a stage is split over: ``$MPC_TRACK_DP_THREADS`` if set (``auto``: the cores this process may use,
    at most 4), else 1.  One by default: on a machine whose cores other work keeps busy the threads wait for them
    (docs/design.md, "GPI", has the measurement)."""
    env = os.environ.get("MPC_TRACK_DP_THREADS", "").strip().lower()
    if env == "auto":
        return max(1, min(4, len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1))
    if env:
        try:
            return max(1, int(env))
        except ValueError:
            pass
    return 1


class StageThreads:
    """Runs a kernel over a stage's heading nodes split into ``threads`` ranges, one thread each (the kernels
    release the GIL); ``threads = 1`` runs it in the caller's thread."""

    def __init__(self, threads: int | None = None):
        self.threads = default_threads() if threads is None else max(1, int(threads))
        self._pool: ThreadPoolExecutor | None = None

    def run(self, kernel, n: int, *args) -> None:
        """``kernel(i0, i1, *args)`` over ``[0, n)`` in ``threads`` contiguous parts."""
        k = min(self.threads, n)
        if k <= 1:
            kernel(0, n, *args)
            return
        if self._pool is None:
            self._pool = ThreadPoolExecutor(self.threads, thread_name_prefix="dp-stage")
        cuts = np.linspace(0, n, k + 1).round().astype(int)
        jobs = [self._pool.submit(kernel, int(a), int(b), *args) for a, b in zip(cuts[:-1], cuts[1:], strict=True)]
        for job in jobs:
            job.result()

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=True)
            self._pool = None

    def __del__(self):  # pragma: no cover - the pool's threads end with it
        self.close()
