r"""The failure probability on the GPI grid, and the risk model the safety shield filters by (``shield=dp``).

Failure
-------
A step *fails* when the noisy next position leaves the free space (enters a disc at its true radius, or
leaves the workspace: ``Scenario.clearance < 0``, what the metrics count as a collision).  With
``m = m(t, e, u)`` the mean next error (:func:`mpc.dynamics.error_step`) and ``w`` the position noise,

    p_hit(t, e, u) = P( clearance(m_xy + r_{t+1} + w) < 0 ),      w ~ N(0, diag(sigma_x^2, sigma_y^2))

which is :class:`dp.collision.CollisionTerm` with the margin's penalty 0 and the contact penalty 1 (the
grid MDP's own contact term, without its price, evaluated analytically at the mean): the grid MDP built
with those two penalties (:func:`risk_mdp`) holds ``p_hit`` for each stage, node and speed
(``GridMDP.next_collision``).

The recursion
-------------
On the policy's stages, grid, noise kernels ``B`` and multilinear interpolation ``I`` (:mod:`dp.model`),

    F_t(e)    = min_u Q_t(e, u)
    Q_t(e, u) = p_hit(t, e, u) + (1 - p_hit(t, e, u)) * gamma * I[B F_{t+1}](m(t, e, u))        (m on the grid)
              = 1                                                                          (m off the grid)

with ``gamma = 1 - 1/H`` for the shield's look-ahead ``H`` (``shield_horizon``).  ``F_t(e)`` is the least
probability, over all policies, of a failure before the run's end (a finite horizon, ``F_N = 0``) or before
an independent random end time ``tau`` with ``P(tau >= j) = gamma^(j - 1)`` (mean ``H`` steps): the
probability that is killed with probability ``1 - gamma`` after each step.  ``H = 1`` (``gamma = 0``) is
the next step's own ``min_u p_hit``.

*Why this discounted fixed point, and not the H-step recursion* ``F^0 = 0, F^h_t = min_u [p_hit + (1 -
p_hit) I[B F^{h-1}_{t+1}](m)]`` (:func:`finite_risk`, kept to measure): the shield needs ``F^{H-1}_t`` at
every stage, and each of the ``H - 1`` layers needs the one before at every stage, so the H-step table costs
``(H - 1) P`` backups: 19 sweeps of the cycle for ``H = 20``, against about 3 for the discounted fixed point
(the backward sweep contracts by ``gamma^P = 0.95^100 = 0.006``), and ``(H - 1) N`` against ``N`` on a
finite horizon, where the policy itself is one sweep.  Both weigh the near future alike (a failure ``j``
steps ahead counts ``gamma^(j-1)``: 1 at the next step, ``e^-1`` at ``H``), both are probabilities that a
Monte Carlo run checks (runs of ``H`` steps, or of a geometric length), and the shield's rule only needs a
risk that grows with what the noise can do within a few seconds.  Measured on the default grid by the
results page's ``shield`` part (``python -m lab.benchmarks.shield solve`` alone).

*An upper bound.*  The form treats "a failure now" and "the next state's risk" as independent; near a disc
they are not (the noise that does not hit lands on the far side, where the risk is lower), so the near-disc
noise is counted twice and ``F`` is conservative: against a Monte Carlo of the safest policy on the
default grid it is above the observed frequency at most states, by a factor of up to a few near the
reference and far more on the coarse outer cells (the results page's ``shield`` part; docs/shield.md).
Conditioning the continuation on not having hit (the nodes inside a disc masked) removes most of it on
fine cells, but on the coarse outer cells it underestimates, and the safest policy drives into the
underestimate: not used.

*Off the grid.*  A mean next error beyond the position axes counts as a failure (``Q = 1``): the grid
cannot say what happens there, so the shield treats it as the worst.  On the default grid (axes out to the
workspace's size) no error of a robot inside the workspace is off it; on a smaller grid the shield keeps
the robot where its grid reaches, and a state already off it has ``F* = 1`` (every control alike: the
proposal passes).

*Numerics.*  The backup is the Bellman backup's expectation (the stencils of :mod:`dp.kernels`, one
compiled kernel a stage: :func:`dp.kernels.risk_backup`); ``p_hit`` and the off-grid flag do not depend on
the turn rate, so the minimum over ``w`` is taken first, then ``Q`` formed and minimised over ``v``.  The
grid MDP's dense form (``backend="dense"``, :meth:`dp.model.GridMDP.expected_next`) is the reference.  The
fixed point is solved by :func:`dp.solvers.solve` (value iteration, backward sweeps, stopped with the
guarantee ``||F - F*||_inf <= tol``; a finite horizon by one backward sweep), the table kept in float32 and
saved with the policy (:class:`dp.policy.RiskTable`).

At a continuous state
---------------------
The shield (:mod:`mpc.controllers.shield`) asks ``Q_F(x, u)`` at the robot's state, as the GPI controller's look-ahead
does for its value: ``e = Scenario.error(x, k)``, ``(t, t') = GPIController.stages(k)``, ``m`` from the
continuous ``e`` (:func:`dp.model.next_mean`),

    Q_F(x, u) = p_hit(m_xy + r_{k+1}) + (1 - p_hit) * gamma * I[B F_{t'}](m)        (1 with m off the grid)

(``p_hit`` with the scheduled movers of step ``k`` in it, as in the table: :mod:`dp.collision`.)

``p_hit`` from the collision term at the continuous mean (:func:`dp.collision.penalty_at`), ``I`` trilinear
on ``B F`` (kept for every stage).  :class:`GridRisk` evaluates it in one compiled kernel (numba, as
:mod:`dp.rollout`: a few tens of nanoseconds a control), :meth:`GridRisk.q_reference` in plain numpy (the
same numbers, for tests).

Moving agents
-------------
The scheduled movers are in ``p_hit`` and so in ``F`` (:mod:`dp.collision`: the policy's stages carry them).  The
pedestrians cannot be: :meth:`GridRisk.agent_q` gives the shield the probability that a control meets an agent
under the agents' forecast (:mod:`dp.agent_risk`), which the shield combines with ``Q_F``.

Calibration
-----------
``F*`` is a probability a Monte Carlo checks: the safest policy (``argmin_u Q_F`` over the fine set at every
step) simulated from a state under the scenario's own noise, each run ended after a geometric number of
steps (mean ``H``), fails with the frequency ``F*`` estimates; on the grid MDP itself (nodes sampled from the
transition rows) the recursion is checked exactly (tests/test_safety.py; the results page's ``shield`` part).
"""

from __future__ import annotations

import contextlib
import sys
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from mpc.agents.predict import AgentForecast
from mpc.controllers.shield import DEFAULT_HORIZON
from mpc.errors import GridError, OptionError, PolicyFileError
from mpc.scenario import Scenario

from . import kernels
from ._blas import single_threaded_blas
from ._numba import jit
from .agent_risk import AgentTerm
from .collision import CollisionTerm, mover_penalty, penalty_at
from .controller import blurred_stages
from .grid import GridSpec, control_grid, interpolate
from .model import DEFAULT_NOISE_CUTOFF, GridMDP, Horizon, ModelOptions, next_mean, noise_kernels
from .policy import Policy, RiskTable, cache_path, peak_memory_mb, save_policy
from .rollout import _cell, _wrap
from .solvers import SolveResult, optimal_sweep, solve
from .sparse import axis_rows

#: bumped when the recursion changes: a stored table of another version is solved again
RISK_VERSION = 3
#: the guaranteed accuracy of a solved table
RISK_TOL = 1e-4
#: the fine control set the shield minimises over (as GPI's look-ahead)
FINE_V, FINE_W = 21, 21


def horizon_gamma(horizon: int) -> float:
    """``gamma = 1 - 1/H``: the discount of a look-ahead of ``H`` steps (mean of the geometric end time)."""
    if isinstance(horizon, bool) or not isinstance(horizon, (int, np.integer)) or horizon < 1:
        raise GridError(f"the shield's horizon must be an integer >= 1, got {horizon!r}")
    return 1.0 - 1.0 / float(horizon)


def risk_mdp(
    scenario: Scenario,
    grid: GridSpec,
    horizon: Horizon | None = None,
    noise_cutoff: float = DEFAULT_NOISE_CUTOFF,
    dtype: Any = np.float32,
) -> GridMDP:
    """The grid MDP of ``grid`` and ``horizon`` (default: the scenario's, :func:`dp.model.horizon_of`) whose
    collision term is ``p_hit`` itself (margin penalty 0, contact penalty 1) and whose exit term flags a mean
    off the grid (penalty 1 a metre); its discount is GPI's default (the recursion rescales it)."""
    options = ModelOptions(
        collision_penalty=0.0, exit_penalty=1.0, noise_cutoff=noise_cutoff, collision_model="next", contact_penalty=1.0
    )
    return GridMDP(scenario, grid, options, dtype=dtype, horizon=horizon)


class RiskMDP:
    """The recursion of the module docstring as a staged model for :func:`dp.solvers.solve`.

    Parameters
    ----------
    mdp : GridMDP
        Built by :func:`risk_mdp` (its collision term is ``p_hit``).
    gamma : float
        The recursion's discount in ``[0, 1]`` (1: the H-step recursion's undiscounted backup).
    """

    def __init__(self, mdp: GridMDP, gamma: float):
        if not 0.0 <= gamma <= 1.0:
            raise GridError(f"the risk's discount must be in [0, 1], got {gamma!r}")
        self.mdp = mdp
        self.gamma = float(gamma)
        self.n_stages = mdp.n_stages
        self.n_values = mdp.n_values
        self.n_controls = mdp.n_controls
        self.cyclic = mdp.cyclic
        self.stage_shape = mdp.stage_shape
        self.dtype = mdp.dtype
        self._scale = np.asarray(self.gamma / mdp.gamma, dtype=mdp.dtype)  # expected_next has the policy's gamma
        self._nodes = np.ogrid[: self.stage_shape[0], : self.stage_shape[1], : self.stage_shape[2]]

    def next_stage(self, t: int) -> int:
        return self.mdp.next_stage(t)

    def initial_value(self) -> np.ndarray:
        """Zeros: no failure yet (and none after a finite horizon's last step)."""
        return np.zeros((self.n_values,) + self.stage_shape, dtype=self.dtype)

    def p_fail(self, t: int) -> np.ndarray:
        """``p_hit`` of stage ``t``, 1 where the mean leaves the grid, ``(n_th, n_v, n_x, n_y)`` float32 (the stage's
        own table of the model, made ``p_fail`` in place: idempotent; do not change it)."""
        s = self.mdp.stage(t)
        p = s.coll
        assert p is not None  # risk_mdp builds the "next" collision model
        np.clip(p, 0.0, 1.0, out=p)
        p[(s.exit_x > 0.0)[..., :, None] | (s.exit_y > 0.0)[..., None, :]] = 1.0
        return p

    def q_values(self, t: int, F_next: np.ndarray) -> np.ndarray:
        """``Q[i_th, v, x, w, y]`` of stage ``t`` (the module docstring's ``Q_t``, every node and control; dense)."""
        A = self.mdp.expected_next(t, np.asarray(F_next, dtype=self.dtype) * self._scale)
        p = self.p_fail(t)[:, :, :, None, :]
        return p + (1.0 - p) * A

    def backup(self, t: int, F_next: np.ndarray, out: Any = None) -> tuple[np.ndarray, np.ndarray]:
        """``(F_t, safest control index)`` of stage ``t``, each ``(n_th, n_x, n_y)`` (into ``out`` where given)."""
        m = self.mdp
        p = self.p_fail(t)
        if m.backend == "dense":
            return self._dense_backup(t, F_next, p, out)
        s = m.stage(t)
        W = np.ascontiguousarray(m.blur(np.asarray(F_next, dtype=self.dtype)), dtype=self.dtype)
        F, pol = out if out is not None else (np.empty(self.stage_shape, self.dtype), np.empty(self.stage_shape, int))
        a0, a1, b0, b1 = m.weights(s, self.gamma)
        m.threads.run(
            kernels.risk_backup, self.stage_shape[0], W, s.th_lo, s.th_f, s.x_lo, a0, a1, s.y_lo, b0, b1, p, F, pol
        )
        return F, pol

    def _dense_backup(self, t, F_next, p, out):
        nw = self.mdp.grid.n_w
        A = self.mdp.expected_next(t, np.asarray(F_next, dtype=self.dtype) * self._scale)  # (th, v, x, w, y)
        Q = A.min(axis=3)  # p_fail does not depend on w: the least future first, (th, v, x, y)
        Q *= 1.0 - p
        Q += p
        iv = Q.argmin(axis=1)  # (th, x, y)
        F = np.take_along_axis(Q, iv[:, None], axis=1)[:, 0]
        th, x, y = self._nodes
        iw = A[th, iv, x, :, y].argmin(axis=-1)  # the turn rate of the chosen speed only
        val, pol = np.minimum(F, 1.0).astype(self.dtype), (iv * nw + iw).astype(np.int32)
        if out is None:
            return val, pol
        out[0][...], out[1][...] = val, pol
        return out

    def evaluator(self, policy: np.ndarray) -> Any:
        raise NotImplementedError("the failure probability is solved by value iteration (method 'vi')")

    def transition_rows(self, t: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Stage ``t``'s transition rows per axis (interpolation, then the node kernel; dense over the next
        nodes): heading ``(n_th, n_w, n_th')``, x ``(n_th, n_v, n_x, n_x')``, y ``(n_th, n_v, n_y, n_y')``.  The
        row of ``(e, u)`` is their product; for tests and the grid chain's Monte Carlo (small grids)."""
        Rth, Rx, Ry = axis_rows(self.mdp)
        return Rth[t], Rx[t], Ry[t]


def finite_risk(model: RiskMDP, H: int) -> np.ndarray:
    """The H-step recursion ``F^0 = 0, F^h_t = min_u [p_hit + (1 - p_hit) I[B F^{h-1}_{t+1}](m)]`` for every
    stage: ``F^H`` ``(n_values, n_theta, n_x, n_y)`` (``model`` undiscounted, ``gamma = 1``); ``H`` sweeps of
    every stage (module docstring: what the shield does not use, and why)."""
    F = model.initial_value()
    with single_threaded_blas():
        for _ in range(int(H)):  # each layer needs the previous one at every stage
            new = F.copy()
            for t in range(model.n_stages):
                new[t] = model.backup(t, F[model.next_stage(t)])[0]
            F = new
    return F


def solve_risk(
    scenario: Scenario, policy: Policy, horizon: int, tol: float = RISK_TOL, progress: bool | None = False
) -> tuple[RiskTable, SolveResult]:
    """Solve the failure probability of ``policy``'s grid for the look-ahead ``horizon``.

    Parameters
    ----------
    scenario : Scenario
        The scenario the policy was solved for.
    policy : Policy
        Its grid, stages and noise cutoff are used (not its value).
    horizon : int
        ``H >= 1``: the discount ``1 - 1/H``.
    tol : float
        The guaranteed accuracy ``||F - F*||_inf``.
    progress : bool or None
        Print the table's size to stderr and show a progress bar (None: when stderr is a terminal).

    Returns
    -------
    (RiskTable, SolveResult)
        The table (float32, in ``[0, 1]``; its ``info`` has the sweeps, bound, build and solve times and the
        peak memory) and the solver's result (with the safest grid policy).
    """
    gamma = horizon_gamma(horizon)
    if progress or (progress is None and sys.stderr.isatty()):
        states = policy.value.size
        print(f"gpi: solving the shield's failure probability (H = {horizon}) on the policy's {states:,} states",
              file=sys.stderr, flush=True)  # fmt: skip
    t0 = time.perf_counter()
    mdp = risk_mdp(scenario, policy.grid, policy.horizon, policy.model.noise_cutoff).prepare()
    build_s = time.perf_counter() - t0
    model = RiskMDP(mdp, gamma)
    if gamma == 0.0:  # one step: Q does not depend on F_{t+1}, one sweep is exact
        t1 = time.perf_counter()
        with single_threaded_blas():
            V, pol, _ = optimal_sweep(model, model.initial_value(), "backward")
        res = SolveResult(
            value=V,
            policy=pol[: model.n_stages],
            method="one step",
            gamma=0.0,
            tol=0.0,
            iterations=1,
            eval_sweeps=0,
            converged=True,
            error_bound=0.0,
            time_s=time.perf_counter() - t1,
        )
    else:
        res = solve(model, "vi", tol=tol, max_iter=500, progress=progress)
    info = {
        "sweeps": res.iterations,
        "error_bound": res.error_bound,
        "converged": res.converged,
        "build_s": build_s,
        "solve_s": res.time_s,
        "peak_memory_mb": peak_memory_mb(),
        "table_mb": res.value.astype(np.float32).nbytes / 2**20,
    }
    value = np.clip(res.value, 0.0, 1.0).astype(np.float32)
    return RiskTable(value, int(horizon), gamma, float(tol), RISK_VERSION, info), res


def stored_risk(policy: Policy, horizon: int, tol: float = RISK_TOL) -> RiskTable | None:
    """``policy``'s stored table if it was solved for this look-ahead, to this accuracy, by this version."""
    r = policy.risks.get(int(horizon))
    if r is None or r.version != RISK_VERSION or r.tol > tol:
        return None
    return r


# ----------------------------------------------------------------------------- the compiled Q_F
@jit
def _risk_q(x, r0, r1, BF, ext_th, ext_x, ext_y, gamma, dt, P, discs, tables, cell_start, cell_items, k, MV, U, out):
    """``Q_F(x, u)`` for each row of ``U`` into ``out`` (module docstring), with ``BF`` one stage's ``B F``,
    ``P .. cell_items`` the collision term's arrays (:attr:`dp.collision.CollisionTerm.args`) and ``MV`` its movers'
    table (step ``k``'s movers, :func:`dp.collision.mover_penalty`)."""
    n_th, n_x, n_y = BF.shape[0], BF.shape[1], BF.shape[2]
    eth = _wrap(x[2] - r0[2])
    X0 = (x[0] - r0[0]) + r0[0]
    Y0 = (x[1] - r0[1]) + r0[1]
    TH = eth + r0[2]
    c = dt * np.cos(TH)
    s = dt * np.sin(TH)
    x_lo, x_hi, y_lo, y_hi = ext_x[0], ext_x[n_x - 1], ext_y[0], ext_y[n_y - 1]
    th0 = ext_th[0]
    for i in range(U.shape[0]):
        v = U[i, 0]
        mx = (X0 + c * v) - r1[0]
        my = (Y0 + s * v) - r1[1]
        if not (x_lo <= mx <= x_hi and y_lo <= my <= y_hi):  # off the grid: a failure
            out[i] = 1.0
            continue
        mth = _wrap(_wrap((TH + dt * U[i, 1]) - r1[2]))
        if mth < th0:
            mth = mth + 2.0 * np.pi
        ix, fx = _cell(ext_x, mx, n_x - 1)
        iy, fy = _cell(ext_y, my, n_y - 1)
        it, ft = _cell(ext_th, mth, n_th)
        jt = (it + 1) % n_th
        gx0, gy0, g0 = 1.0 - fx, 1.0 - fy, 1.0 - ft
        acc = 0.0
        acc += g0 * gx0 * gy0 * BF[it, ix, iy]
        acc += ft * gx0 * gy0 * BF[jt, ix, iy]
        acc += g0 * fx * gy0 * BF[it, ix + 1, iy]
        acc += ft * fx * gy0 * BF[jt, ix + 1, iy]
        acc += g0 * gx0 * fy * BF[it, ix, iy + 1]
        acc += ft * gx0 * fy * BF[jt, ix, iy + 1]
        acc += g0 * fx * fy * BF[it, ix + 1, iy + 1]
        acc += ft * fx * fy * BF[jt, ix + 1, iy + 1]
        p = penalty_at(mx + r1[0], my + r1[1], P, discs, tables, cell_start, cell_items)
        if MV.shape[1] > 0:
            px, py = mx + r1[0], my + r1[1]
            p += mover_penalty(px, py, 0.5 * (x[0] + px), 0.5 * (x[1] + py), k, P, MV, tables)
        p = 0.0 if p < 0.0 else (1.0 if p > 1.0 else p)
        q = p + (1.0 - p) * gamma * acc
        out[i] = q if q < 1.0 else 1.0


@jit
def _safest_batch(
    X, r0, r1, BF, ext_th, ext_x, ext_y, gamma, dt, P, discs, tables, cell_start, cell_items, k, MV, U, u, q
):
    """For each state ``X[j]`` (one step's references ``r0``, ``r1``): the safest control of ``U`` and its ``Q_F``."""
    qs = np.empty(U.shape[0])
    for j in range(X.shape[0]):
        _risk_q(
            X[j], r0, r1, BF, ext_th, ext_x, ext_y, gamma, dt, P, discs, tables, cell_start, cell_items, k, MV, U, qs
        )
        i = int(np.argmin(qs))
        u[j, 0], u[j, 1] = U[i, 0], U[i, 1]
        q[j] = qs[i]


class GridRisk:
    """The risk model of ``shield=dp`` (:class:`mpc.controllers.shield.RiskModel`): ``Q_F`` on a solved
    :class:`RiskTable`.

    Parameters
    ----------
    scenario : Scenario
        The scenario the policy was solved for.
    policy : Policy
        Its grid, stages and noise cutoff.
    table : RiskTable
        ``F`` on that grid.
    fine_v, fine_w : int
        The fine control set ``U_f`` (uniform over the bounds, ``w`` fastest).
    """

    def __init__(
        self, scenario: Scenario, policy: Policy, table: RiskTable, fine_v: int = FINE_V, fine_w: int = FINE_W
    ):
        policy.check_scenario(scenario)
        self.scenario, self.policy, self.table = scenario, policy, table
        self.horizon, self.gamma = table.horizon, float(table.gamma)
        self.periodic, self.n_stages = policy.horizon.periodic, policy.horizon.stages
        grid = policy.grid
        self.axes = (grid.theta_axis, grid.x_axis, grid.y_axis)
        self.ext = tuple(np.ascontiguousarray(a._ext, dtype=float) for a in self.axes)
        self.controls = control_grid(scenario, fine_v, fine_w)
        self.dt = float(scenario.dt)
        kernels = noise_kernels(scenario, grid, policy.model.noise_cutoff)
        self.BF = blurred_stages(kernels, np.asarray(table.value, dtype=np.float32))  # B F_t of every stage, once
        self.field = CollisionTerm(scenario, 0.0, 1.0)
        period = int(getattr(scenario.reference, "period_steps", 0) or 0)
        self._period = period
        self._refs = scenario.reference_at(np.arange((period or scenario.steps + 1) + 1))
        self._q = np.empty(len(self.controls) + 1)
        self._agents: dict[int, AgentTerm] = {}
        self.q(0, np.asarray(scenario.start, dtype=float), self.controls[:1])  # compiles (or loads) the kernel now

    #: the table and Q_F hold the scheduled movers (dp.collision): the shield's agent term leaves them out
    sees_movers = True

    def agent_q(self, k: int, x: np.ndarray, U: np.ndarray, forecast: AgentForecast | None) -> np.ndarray:
        """The agent term ``P_agents`` (:mod:`dp.agent_risk`) of each row of ``U`` at state ``x`` under
        ``forecast``, its look-ahead the forecast's length (``T`` steps: ``2T + 1`` half steps).

        Parameters
        ----------
        k : int
            The step (unused: the forecast is of this step).
        x : ndarray
            ``(3,)`` the state.
        U : ndarray
            ``(m, 2)`` controls.
        forecast : AgentForecast or None
            The agents' forecast.

        Returns
        -------
        ndarray
            ``(m,)`` probabilities in ``[0, 1]``.
        """
        if forecast is None or not forecast.n:
            return np.zeros(len(U))
        steps = (forecast.centers.shape[1] - 1) // 2
        term = self._agents.get(steps)
        if term is None:
            term = self._agents[steps] = AgentTerm(self.scenario, steps)
        return term.q(x, U, forecast)

    def stages(self, k: int) -> tuple[int, int]:
        """``(t, t')``: the stage of step ``k`` and the value stage after it (as :meth:`GPIController.stages`)."""
        S = self.n_stages
        if self.periodic:
            return k % S, (k + 1) % S
        t = min(k, S - 1)
        return t, t + 1

    def _ref(self, k: int) -> np.ndarray:
        if self._period:
            return self._refs[k % self._period]
        return self._refs[k] if k < len(self._refs) else self.scenario.reference_at(k)

    def q(self, k: int, x: np.ndarray, U: np.ndarray) -> np.ndarray:
        """``Q_F(x, u)`` at step ``k`` for each row of ``U`` ``(m, 2)`` (compiled; module docstring).

        Parameters
        ----------
        k : int
            The step.
        x : ndarray
            ``(3,)`` the state.
        U : ndarray
            ``(m, 2)`` controls.

        Returns
        -------
        ndarray
            ``(m,)`` probabilities in ``[0, 1]``.
        """
        U = np.ascontiguousarray(U, dtype=float)
        out = self._q[: len(U)] if len(U) <= len(self._q) else np.empty(len(U))
        _risk_q(np.asarray(x, dtype=float), *self._tables(k), U, out)
        return out.copy()

    def _tables(self, k: int) -> tuple:
        """The kernels' arguments of step ``k`` between the state and the controls."""
        _, tn = self.stages(k)
        th, xx, yy = self.ext
        args = (self._ref(k), self._ref(k + 1), self.BF[tn], th, xx, yy, self.gamma, self.dt, *self.field.args)
        return (*args, int(k), self.field.movers)

    def q_reference(self, k: int, x: np.ndarray, U: np.ndarray) -> np.ndarray:
        """:meth:`q` in plain numpy (the GPI look-ahead's own functions): the same numbers, for tests."""
        sc = self.scenario
        e = sc.error(np.asarray(x, dtype=float), k)
        _, tn = self.stages(k)
        m = next_mean(sc, k, e, np.asarray(U, dtype=float))
        _, ax_x, ax_y = self.axes
        off = (ax_x.excess(m[:, 0]) + ax_y.excess(m[:, 1])) > 0.0
        future = interpolate(self.BF[tn], self.axes, m[:, [2, 0, 1]])
        r1 = sc.reference_at(k + 1)
        px, py = m[:, 0] + r1[0], m[:, 1] + r1[1]
        p = self.field(px, py) + self.field.movers_at(k, px, py, 0.5 * (x[0] + px), 0.5 * (x[1] + py))
        p = np.clip(p, 0.0, 1.0)
        return np.where(off, 1.0, np.minimum(p + (1.0 - p) * self.gamma * future, 1.0))

    def least(self, k: int, x: np.ndarray) -> tuple[float, np.ndarray]:
        """``(F*(x), u_s)``: the least ``Q_F`` over the fine set and its control."""
        q = self.q(k, x, self.controls)
        i = int(np.argmin(q))
        return float(q[i]), self.controls[i].copy()

    def safest(self, k: int, X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """For a batch of states ``X`` ``(n, 3)`` at step ``k``: the safest controls ``(n, 2)`` and ``F*`` ``(n,)``."""
        X = np.ascontiguousarray(X, dtype=float)
        u, q = np.empty((len(X), 2)), np.empty(len(X))
        _safest_batch(X, *self._tables(k), self.controls, u, q)
        return u, q


# ----------------------------------------------------------------------------- the provider
def risk_model(
    scenario: Scenario,
    owner: str,
    policy: Any = None,
    horizon: int = DEFAULT_HORIZON,
    tol: float = RISK_TOL,
    **gpi_options: Any,
) -> GridRisk:
    """The ``shield=dp`` risk model of ``scenario``: ``F`` on the scenario's GPI policy (the file ``policy``, or the
    cached solve of ``--solver gpi``), from the policy where it holds one for ``horizon``, else solved now (and
    stored in the cache's policy file; a user's file is never rewritten).

    Parameters
    ----------
    scenario : Scenario
        The scenario.
    owner : str
        The controller's name, for error messages.
    policy : str or Policy, optional
        A policy file (or a loaded policy); None: the cache.
    horizon : int
        The shield's look-ahead ``H``.
    tol : float
        The accuracy of a table solved now.
    **gpi_options
        :class:`~dp.controller.GPIOptions` of the policy (grid, penalties, ...), where not the defaults.

    Returns
    -------
    GridRisk

    Raises
    ------
    OptionError
        One line naming ``owner``'s ``shield`` where no policy can be built for the scenario.
    """
    from .controller import GPIOptions

    where = f"{owner}: shield=dp"
    if isinstance(policy, Policy):
        pol, options = policy, None
    else:
        if policy:
            gpi_options["policy"] = str(policy)
        options = GPIOptions.build(where, gpi_options)
        pol, _ = options.solved_policy(scenario, where, shield=True)
    table = stored_risk(pol, horizon, tol)
    if table is None:
        try:
            table, _ = solve_risk(scenario, pol, horizon, tol, progress=None if options is None else options.progress)
        except GridError as exc:
            raise OptionError(f"{where}: {exc}") from None
        pol.risks[table.horizon] = table
        if options is not None and not options.policy and options.cache:
            _store(pol, lambda: cache_path(scenario, options.grid_spec(), options.model_options(), options.value_tol))
    try:
        return GridRisk(scenario, pol, table)
    except PolicyFileError as exc:
        raise OptionError(f"{where}: {exc}") from None


def _store(policy: Policy, path: Callable[[], Any]) -> None:
    """Save ``policy`` (now with its table) over its cache entry; a read-only cache is not an error."""
    with contextlib.suppress(OSError):
        save_policy(policy, path())
