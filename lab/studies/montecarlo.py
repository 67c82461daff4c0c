"""Monte Carlo estimates of a failure probability, and their intervals: what checks the shield's ``F*``.

:func:`failure_runs` simulates the safest policy of a :class:`dp.safety.GridRisk` (``argmin_u Q_F`` over the
fine set at every step) from a state under the scenario's own noise, each run ended after a geometric number
of steps (mean ``H``), and counts the runs that fail: the observed frequency estimates the ``F*`` the shield
reads.  :func:`chain_runs` does the same on the grid MDP itself (nodes sampled from the transition rows),
which checks the recursion exactly.  :func:`wilson` is the binomial interval both are read with.
"""

from __future__ import annotations

import math

import numpy as np

from mpc.dynamics import unicycle_step
from mpc.geometry import wrap_angle

from dp.safety import GridRisk, RiskMDP


def failure_runs(
    risk: GridRisk, k0: int, x0: np.ndarray, runs: int, rng: np.random.Generator, max_steps: int | None = None
) -> tuple[int, int]:
    """Simulate the safest policy from state ``x0`` at step ``k0`` under the scenario's noise, ``runs`` times,
    each run ended after a geometric number of steps (``P(length >= j) = gamma^(j-1)``, mean ``H``).

    Parameters
    ----------
    risk : GridRisk
        The model whose safest policy (``argmin Q_F`` over the fine set) is applied.
    k0 : int
        The first step.
    x0 : ndarray
        ``(3,)`` the start.
    runs : int
        How many runs.
    rng : numpy.random.Generator
        The noise and the lengths.
    max_steps : int, optional
        A cap on the length (default: the longest drawn).

    Returns
    -------
    (int, int)
        The runs that failed (a next position with ``clearance < 0``), and the runs.
    """
    sc = risk.scenario
    std = np.asarray(sc.noise.std, dtype=float)
    gamma = risk.gamma
    lengths = np.ones(runs, dtype=int) if gamma == 0.0 else rng.geometric(1.0 - gamma, size=runs)
    if max_steps is not None:
        lengths = np.minimum(lengths, max_steps)
    X = np.tile(np.asarray(x0, dtype=float), (runs, 1))
    alive = np.ones(runs, dtype=bool)
    failed = np.zeros(runs, dtype=bool)
    for j in range(int(lengths.max())):  # steps of the runs, each vectorised over the runs still going
        idx = np.flatnonzero(alive & (lengths > j))
        if not len(idx):
            break
        u, _ = risk.safest(k0 + j, X[idx])
        nxt = unicycle_step(X[idx], u, risk.dt) + rng.standard_normal((len(idx), 3)) * std
        nxt[:, 2] = wrap_angle(nxt[:, 2])
        X[idx] = nxt
        hit = sc.clearance(nxt[:, :2]) < 0.0
        failed[idx[hit]] = True
        alive[idx[hit]] = False
    return int(failed.sum()), runs


def chain_runs(
    model: RiskMDP, policy: np.ndarray, t0: int, node: tuple[int, int, int], runs: int, rng: np.random.Generator
) -> tuple[int, int]:
    """The grid MDP's own chain under a grid policy: from ``node`` ``(i_th, i_x, i_y)`` at stage ``t0``, each step
    fails with ``p_fail`` (the rows' ``p_hit``, 1 off the grid), else moves to a node drawn from the transition
    row (one draw per axis: the row is their product); runs end after a geometric number of steps (``gamma``)
    or at a finite horizon's end.  Small grids only (dense rows).

    Returns
    -------
    (int, int)
        The runs that failed, and the runs.
    """
    nw = model.mdp.grid.n_w
    rows = {t: model.transition_rows(t) for t in range(model.n_stages)}
    pf = {t: model.p_fail(t) for t in range(model.n_stages)}
    lengths = np.ones(runs, dtype=int) if model.gamma == 0.0 else rng.geometric(1.0 - model.gamma, size=runs)
    state = np.tile(np.array(node), (runs, 1))
    t = np.full(runs, t0)
    alive = np.ones(runs, dtype=bool)
    failed = np.zeros(runs, dtype=bool)
    for j in range(int(lengths.max())):  # steps, each vectorised over the runs still going
        go = alive & (lengths > j) & (t < model.n_stages)
        for s in np.unique(t[go]):  # the runs at one stage at a time (one stage on a periodic cycle's step)
            idx = np.flatnonzero(go & (t == s))
            th, x, y = state[idx].T
            a = policy[s][th, x, y]
            iv, iw = np.divmod(a, nw)
            hit = rng.random(len(idx)) < pf[s][th, iv, x, y]
            failed[idx[hit]], alive[idx[hit]] = True, False
            Rth, Rx, Ry = rows[s]
            for axis, R in enumerate((Rth[th, iw], Rx[th, iv, x], Ry[th, iv, y])):
                cdf = np.cumsum(R, axis=1)
                draw = (rng.random(len(idx))[:, None] * cdf[:, -1:] > cdf).sum(axis=1)
                state[idx, axis] = np.minimum(draw, R.shape[1] - 1)
            t[idx] = model.next_stage(int(s))
    return int(failed.sum()), runs


def wilson(hits: int, n: int, z: float = 3.0) -> tuple[float, float]:
    """The Wilson score interval of a binomial frequency (``z`` standard deviations; 3 by default)."""
    if n <= 0:
        return 0.0, 1.0
    p = hits / n
    d = 1.0 + z * z / n
    centre = (p + z * z / (2 * n)) / d
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / d
    return max(0.0, centre - half), min(1.0, centre + half)
