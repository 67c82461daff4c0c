"""The grid MDP's transitions as explicit rows: per axis (:func:`axis_rows`) and as a tabular MDP (:func:`to_sparse`).

For tests against independent solvers and for QuantEcon, on small grids: the rows of every stage are built at
once (the solvers never build them).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import scipy.sparse as sp

from .grid import GridError
from .solvers import SparseMDP

GridMDP = Any  # dp.model.GridMDP, which imports this module (no import back: the layers test forbids the cycle)


def axis_rows(mdp: GridMDP) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per-axis transition weights of every stage (interpolation, then the node kernel), dense over the next
    nodes: heading ``(S, n_th, n_w, n_th')``, x ``(S, n_th, n_v, n_x, n_x')``, y ``(S, n_th, n_v, n_y, n_y')``."""
    ax_th, ax_x, ax_y = mdp.axes
    Bth, Bx, By = mdp.kernels
    stages = [mdp.stage(t) for t in range(mdp.n_stages)]

    def rows(n, lo, f, periodic, B):
        lo = lo.astype(np.int64)
        hi = (lo + 1) % n if periodic else lo + 1
        R = np.zeros(lo.shape + (n,))
        np.put_along_axis(R, lo[..., None], (1.0 - f)[..., None], axis=-1)
        np.put_along_axis(R, hi[..., None], np.take_along_axis(R, hi[..., None], axis=-1) + f[..., None], axis=-1)
        return R if B is None else R @ B

    th_f = np.stack([s.th_f for s in stages]).astype(float)
    return (
        rows(ax_th.n, np.stack([s.th_lo for s in stages]), th_f, True, Bth),
        rows(ax_x.n, np.stack([s.x_lo for s in stages]), np.stack([s.x_f for s in stages]), False, Bx),
        rows(ax_y.n, np.stack([s.y_lo for s in stages]), np.stack([s.y_f for s in stages]), False, By),
    )


def to_sparse(mdp: GridMDP, max_nnz: float = 5e8) -> SparseMDP:
    """The same MDP as explicit state-action rows (QuantEcon's ``s_indices``/``a_indices`` form).

    Rows are ordered state-major (state = ``((t n_th + i_th) n_x + i_x) n_y + i_y``), control fastest; ``P`` is
    CSR ``(n_states * n_controls, n_states)``.  A finite horizon's terminal stage ``N`` becomes absorbing states
    that cost ``(1 - gamma) V(N, .)`` a step under every control, so the one-stage tabular MDP's fixed point is
    the finite-horizon value (``gamma < 1``).
    """
    if not mdp.cyclic and not mdp.gamma < 1.0:
        raise GridError(
            "to_sparse: a finite horizon is exported with an absorbing terminal stage, which needs gamma < 1"
        )
    Rth, Rx, Ry = axis_rows(mdp)

    def compact(R):
        k = int((R > 0).sum(-1).max())
        idx = np.argsort(-R, axis=-1, kind="stable")[..., :k]
        return idx, np.take_along_axis(R, idx, axis=-1)

    (jth, pth), (jx, px), (jy, py) = compact(Rth), compact(Rx), compact(Ry)
    kth, kx, ky = jth.shape[-1], jx.shape[-1], jy.shape[-1]
    nth, nx, ny = mdp.stage_shape
    nv, nw = mdp.grid.n_v, mdp.grid.n_w
    ns = nth * nx * ny
    K = kth * kx * ky
    L = mdp.n_states * mdp.n_controls
    if max_nnz < L * K:
        raise GridError(f"to_sparse: {L:,} rows x {K} entries is too large to materialise; use a smaller grid")
    S = mdp.n_stages
    data = np.zeros((mdp.n_values, nth, nx, ny, nv, nw, kth, kx, ky))
    cols = np.zeros(data.shape, dtype=np.int32)
    costs = np.empty((mdp.n_values, nth, nx, ny, nv, nw))
    for t in range(S):  # one stage at a time keeps the temporaries small
        base = mdp.next_stage(t) * ns
        # dims: th, x, y, v, w, kth, kx, ky
        a_th = pth[t][:, None, None, None, :, :, None, None]  # (th,1,1,1,w,kth,1,1)
        a_x = px[t].transpose(0, 2, 1, 3)[:, :, None, :, None, None, :, None]  # (th,x,1,v,1,1,kx,1)
        a_y = py[t].transpose(0, 2, 1, 3)[:, None, :, :, None, None, None, :]  # (th,1,y,v,1,1,1,ky)
        data[t] = a_th * a_x * a_y
        j_th = jth[t][:, None, None, None, :, :, None, None]
        j_x = jx[t].transpose(0, 2, 1, 3)[:, :, None, :, None, None, :, None]
        j_y = jy[t].transpose(0, 2, 1, 3)[:, None, :, :, None, None, None, :]
        cols[t] = base + (j_th * nx + j_x) * ny + j_y
        costs[t] = stage_costs(mdp, t)
    if not mdp.cyclic:  # the terminal stage: each state stays put
        data[S, ..., 0, 0, 0] = 1.0
        cols[S] = (S * ns + np.arange(ns)).reshape(nth, nx, ny, 1, 1, 1, 1, 1)
        costs[S] = (1.0 - mdp.gamma) * mdp.terminal_value().astype(float)[..., None, None]
    indptr = np.arange(0, L * K + 1, K, dtype=np.int64)
    Pm = sp.csr_matrix((data.reshape(-1), cols.reshape(-1), indptr), shape=(L, mdp.n_states))
    Pm.eliminate_zeros()
    return SparseMDP(costs=costs.reshape(-1), P=Pm, n_states=mdp.n_states, n_controls=mdp.n_controls, gamma=mdp.gamma)


def stage_costs(mdp: GridMDP, t: int) -> np.ndarray:
    """``c(t, e, u)`` of every node and control of stage ``t``, ``(n_th, n_x, n_y, n_v, n_w)`` float64."""
    s = mdp.stage(t)
    c = mdp.costs.state + mdp.node_collision(t)[None]  # (th, x, y)
    c = c[..., None, None] + mdp.costs.control[None, None, None]
    c = c + s.exit_x.transpose(0, 2, 1)[:, :, None, :, None] + s.exit_y.transpose(0, 2, 1)[:, None, :, :, None]
    if s.coll is not None:
        c = c + s.coll.transpose(0, 2, 3, 1).astype(float)[..., None]
    return c
