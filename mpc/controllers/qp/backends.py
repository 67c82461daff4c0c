"""The solvers of the convex CEC's QP: OSQP directly, any qpsolvers backend, and the cvxpy model.

Each backend solves the QP that :meth:`LinearisedQP.linearise <mpc.controllers.qp.layout.LinearisedQP.linearise>`
last wrote, from a primal (and, where the solver takes one, dual) warm start, and
returns a :class:`QPSolution`: the solver's status word, whether its answer is trusted,
the primal ``z`` in the layout's order and the duals ``y`` in its row order, OSQP's sign
convention (``P z + q + A' y = 0``).

* :class:`OSQPBackend`: one ``osqp.OSQP`` object set up once on the layout's arrays; a
  solve updates ``q, l, u, Px, Ax`` and warm-starts primal and dual, within an iteration
  cap and a time limit of its own (the controller's step budget and deadline).
* :class:`QpsolversBackend`: the same QP through :func:`qpsolvers.solve_problem`, rows as
  equalities ``A_eq z = b`` and inequalities ``G z <= h``, controls and slacks as variable
  bounds; the objective is scaled by ``10 / slack_penalty`` (a constant factor: the same
  minimiser, duals rescaled back), which some solvers' infeasibility tests need.
* :class:`CvxpyBackend`: the QP as written in :mod:`mpc.controllers.qp.cvxpy_model` (cvxpy
  Parameters, compiled once), around the same nominal point.

The qpsolvers and cvxpy backends return the duals of the equality rows only (the dynamics),
which is all the SQP's merit weight and the stopped-stage correction read from them.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass
from typing import Any

import numpy as np
import scipy.sparse as sp

from ...errors import OptionError
from ..budget import BACKEND_SOLVE_CAP_MS, Cut
from .layout import Linearisation, LinearisedQP


@dataclass(frozen=True, slots=True)
class QPSolution:
    """One QP solve: the solver's status text, whether it is trusted, primal, duals, solver iterations, and
    ``cut``: the solve was stopped by its time limit (``deadline``) or iteration cap (``budget``), not by
    the problem."""

    status: str
    ok: bool
    z: np.ndarray
    y: np.ndarray
    iterations: int
    cut: Cut | None = None


class OSQPBackend:
    """The QP in one OSQP object, set up once; each solve updates values and warm-starts.

    ``direct``: call the extension object that osqp 1.x's wrapper itself drives
    (``OSQP._solver``), skipping the wrapper's per-call copies and result namespace
    (osqp is pinned to major version 1; ``tests/test_qp.py`` checks that this path exists
    and gives the public API's answers).  Without it, or where it is missing, the public
    ``update`` / ``warm_start`` / ``solve``.
    """

    dual_warm_start = True

    def __init__(
        self, qp: LinearisedQP, settings: dict[str, Any], *, accept_inaccurate: bool = True, direct: bool = True
    ):
        import osqp

        self.qp = qp
        self.solver = osqp.OSQP()
        self.solver.setup(qp.P, qp.q, qp.A, qp.l, qp.u, **settings)
        self.rho0 = float(self.solver.settings.rho)
        ext = getattr(self.solver, "_solver", None) if direct else None
        needed = ("update_data_vec", "update_data_mat", "warm_start", "solve", "info", "solution")
        self._ext = ext if ext is not None and all(hasattr(ext, a) for a in needed) else None
        statuses = osqp.SolverStatus
        self.status_words = {
            int(v): k.removeprefix("OSQP_").lower().replace("_", " ") for k, v in statuses.__members__.items()
        }
        solved = int(statuses.OSQP_SOLVED)
        self.trusted = {solved, int(statuses.OSQP_SOLVED_INACCURATE)} if accept_inaccurate else {solved}
        #: the codes of a solve stopped by its limits rather than by the problem
        self.cuts = {
            int(statuses.OSQP_TIME_LIMIT_REACHED): Cut.DEADLINE,
            int(statuses.OSQP_MAX_ITER_REACHED): Cut.BUDGET,
        }
        self._no_duals = np.zeros(qp.m)
        self._settings = self.solver.settings
        self._max_iter = int(self._settings.max_iter)
        self._no_time_limit = float(self._settings.time_limit)
        self._limits = (self._max_iter, self._no_time_limit)  # what the solver is set to now

    @property
    def direct(self) -> bool:
        """Whether solves go through the extension object (see the class docstring)."""
        return self._ext is not None

    def solve(
        self,
        point: Linearisation,
        z0: np.ndarray,
        y0: np.ndarray | None,
        max_iter: int | None = None,
        time_limit_ms: float | None = None,
    ) -> QPSolution:
        """One solve; ``max_iter`` (at most the set-up's) and ``time_limit_ms`` bound this one."""
        qp, ext = self.qp, self._ext
        y0 = y0 if y0 is not None else self._no_duals
        limits = (
            self._max_iter if max_iter is None else min(int(max_iter), self._max_iter),
            self._no_time_limit if time_limit_ms is None else max(1e-3 * float(time_limit_ms), 1e-7),  # OSQP: seconds
        )
        if limits != self._limits:  # a settings update copies a few scalars: no refactorisation
            self._limits = limits
            self._settings.max_iter, self._settings.time_limit = limits
            if ext is not None:
                ext.update_settings(self._settings)
            else:
                self.solver.update_settings(max_iter=limits[0], time_limit=limits[1])
        if ext is not None:
            ext.update_data_vec(q=qp.q, l=qp.l, u=qp.u)
            ext.update_data_mat(P_x=qp.Px, P_i=None, A_x=qp.Ax, A_i=None)
            ext.warm_start(z0, y0)
            ext.solve()
            info, sol = ext.info, ext.solution
            code, z, y, iterations = int(info.status_val), sol.x, sol.y, int(info.iter)
        else:
            self.solver.update(q=qp.q, l=qp.l, u=qp.u, Px=qp.Px, Ax=qp.Ax)
            self.solver.warm_start(x=z0, y=y0)
            res = self.solver.solve(raise_error=False)
            code, z, y, iterations = int(res.info.status_val), res.x, res.y, int(res.info.iter)
        return QPSolution(
            self.status_words.get(code, str(code)), code in self.trusted, z, y, iterations, self.cuts.get(code)
        )

    def restart(self) -> None:
        """Forget what OSQP adapted during earlier solves (its step size ``rho``), so that a cold
        start solves the same QPs whatever ran before (one refactorisation; cold starts only)."""
        self.solver.update_settings(rho=self.rho0)


class QpsolversBackend:
    """The same QP through :func:`qpsolvers.solve_problem` (rebuilt per solve; primal warm start).

    A backend that takes a time limit is given :data:`~mpc.controllers.budget.BACKEND_SOLVE_CAP_MS` (in
    its option :attr:`TIME_LIMIT_OPTION`, in seconds) unless the settings set that option themselves.
    """

    dual_warm_start = False
    #: the option by which a qpsolvers backend takes a time limit in seconds (the others take none)
    TIME_LIMIT_OPTION = {
        "highs": "time_limit",
        "clarabel": "time_limit",
        "scs": "time_limit_secs",
        "osqp": "time_limit",
    }

    def __init__(self, qp: LinearisedQP, solver: str, settings: dict[str, Any] | None = None):
        import qpsolvers

        if solver not in qpsolvers.available_solvers:
            raise OptionError(
                f"backend: qpsolvers backend '{solver}' is not installed; "
                f"installed: {', '.join(sorted(qpsolvers.available_solvers))}"
            )
        self.qp, self.solver, self.settings = qp, solver, dict(settings or {})
        option = self.TIME_LIMIT_OPTION.get(solver)
        if option is not None:
            self.settings.setdefault(option, 1e-3 * BACKEND_SOLVE_CAP_MS)
        self.dense = solver not in qpsolvers.sparse_solvers
        self._qpsolvers = qpsolvers
        # rows as qpsolvers wants them: equalities, then inequalities G z <= h; bounds on variables
        self.eq = np.arange(qp.r_obs)
        self.objective_scale = 10.0 / qp.slack_penalty
        self.lb = np.full(qp.n, -np.inf)  # variable bounds: controls and slacks (constant)
        self.ub = np.full(qp.n, np.inf)
        self.lb[qp.slices["U"]], self.ub[qp.slices["U"]] = np.tile(qp.u_min, qp.T), np.tile(qp.u_max, qp.T)
        self.lb[qp.slices["S"]] = self.lb[qp.slices["A"]] = 0.0

    def solve(
        self,
        point: Linearisation,
        z0: np.ndarray,
        y0: np.ndarray | None,
        max_iter: int | None = None,
        time_limit_ms: float | None = None,
    ) -> QPSolution:
        """One solve (``max_iter`` and ``time_limit_ms`` are OSQP's: ignored here, the controller does not
        honour deadlines; the backend's own cap stands)."""
        qp, qps = self.qp, self._qpsolvers
        P, q, A, l, u = qp.matrices()
        A = A.tocsr()
        # the rows' finite sides only (which are finite changes: a cold start's first phase drops the obstacles)
        rows = np.concatenate([np.arange(qp.r_obs, qp.r_u), np.arange(qp.r_agents, qp.m)])
        lower, upper = rows[np.isfinite(l[rows])], rows[np.isfinite(u[rows])]
        G = sp.vstack([-A[lower], A[upper]]).tocsc()
        h = np.concatenate([-l[lower], u[upper]])
        Aeq, beq = A[self.eq].tocsc(), l[self.eq]
        if self.dense:
            P, G, Aeq = P.toarray(), G.toarray(), Aeq.toarray()
        c = self.objective_scale
        problem = qps.Problem(P * c, q * c, G, h, Aeq, beq, self.lb, self.ub)
        with warnings.catch_warnings():  # e.g. "warm-start values are not available for this solver"
            warnings.simplefilter("ignore")
            sol = qps.solve_problem(problem, solver=self.solver, initvals=z0, verbose=False, **self.settings)
        z = np.array(sol.x, dtype=float) if sol.x is not None else np.full(qp.n, np.nan)  # a copy we may write
        y = np.zeros(qp.m)
        if sol.y is not None and len(sol.y) == len(self.eq):
            y[self.eq] = np.asarray(sol.y, dtype=float) / c
        found = bool(sol.found)
        return QPSolution("solved" if found else "not solved", found, z, y, -1)

    def restart(self) -> None:
        """Nothing persists between solves."""


class CvxpyBackend:
    """The QP as :class:`mpc.controllers.qp.cvxpy_model.ParametricQP` states it, re-solved each step."""

    dual_warm_start = False

    def __init__(self, qp: LinearisedQP, solver: str = "CLARABEL", *, accept_inaccurate: bool = True):
        from .cvxpy_model import ParametricQP

        self.qp = qp
        self.model = ParametricQP(
            qp.scenario,
            qp.T,
            slack_penalty=qp.slack_penalty,
            heading_reg=qp.heading_reg,
            v_floor=qp.v_floor,
            disc_slots=qp.n_rows if qp.slotted else 0,
            agent_slots=qp.n_agents,
            agent_stages=qp.agent_stages,
            agent_midpoints=qp.agent_midpoints,
            agent_penalty=qp.agent_penalty,
        )
        self.solver = solver
        self.trusted = {"optimal", "optimal_inaccurate"} if accept_inaccurate else {"optimal"}

    def solve(
        self,
        point: Linearisation,
        z0: np.ndarray,
        y0: np.ndarray | None,
        max_iter: int | None = None,
        time_limit_ms: float | None = None,
    ) -> QPSolution:
        """One solve (the limits are OSQP's: ignored here; the controller does not honour deadlines)."""
        import cvxpy as cp

        qp = self.qp
        model = self.model
        model.set_nominal(
            point.e0, point.window.ref, point.E, point.U, y=point.y, margins=point.margins, agents=point.agents
        )
        try:
            status, iterations = model.solve(self.solver, obstacles=point.obstacles)
        except cp.error.SolverError as exc:
            return QPSolution(f"solver error: {exc}", False, np.full(qp.n, np.nan), np.zeros(qp.m), -1)
        if status not in ("optimal", "optimal_inaccurate"):
            return QPSolution(status, False, np.full(qp.n, np.nan), np.zeros(qp.m), iterations)
        z = qp.pack(*model.solution())
        if qp.nA:
            qp.agent_slacks(z)[:] = model.agent_slack_values()
        y = np.zeros(qp.m)
        y[: qp.nE] = model.dynamics_duals()
        return QPSolution(status, status in self.trusted, z, y, iterations)

    def restart(self) -> None:
        """Nothing persists between solves."""
