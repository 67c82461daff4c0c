r"""Value iteration, policy iteration and generalised (modified) policy iteration, for cost-minimising MDPs.

A model is solved stage by stage.  It has ``n_stages`` stages of shape ``stage_shape``;
stage ``t``'s values depend only on stage ``next_stage(t)``'s (a cycle of length
``n_stages``), through

    (T V)_t = min_a  c_t(., a) + gamma P_t(a) V_{t+1}           (``model.backup(t, V_next)``)
    (T_pi V)_t =     c_t(., pi) + gamma P_t(pi) V_{t+1}          (``model.evaluator(pi).evaluate``)

A plain tabular MDP (:class:`SparseMDP`, like QuantEcon's ``DiscreteDP``) is one stage that
leads to itself; the tracking MDP (:class:`dp.model.GridMDP`) of a periodic reference is
``P = 100`` stages in a cycle (``t = k mod P``).

Finite horizons
---------------
A model with ``cyclic = False`` has stages ``0..N-1`` leading to ``t + 1`` and a terminal
stage ``N`` whose value ``model.initial_value()[N]`` is given.  Its Bellman equation is solved
exactly by one backward sweep ``t = N-1, ..., 0`` (backward induction), whatever the method;
the result has ``method = "backward"``, ``error_bound = 0`` and a policy of ``N`` stages.  The sweep
streams: stage ``t``'s backup reads the value of stage ``t + 1`` and writes stage ``t``'s value and
greedy control straight into the result's arrays (the value in the model's dtype, the control as the
smallest unsigned integer that holds the control count), so its memory is those arrays and one
stage's work, however many stages there are.

Sweeps
------
A *sweep* updates every stage once.  ``order="backward"`` (default) visits ``t = P-1, ..., 0``
and uses each new stage at once (Gauss-Seidel over ``t``): stage ``P-1`` is computed from the old
stage ``0``, stage ``P-2`` from the new stage ``P-1``, ..., so after one sweep stage 0 has been
pushed through all ``P`` backups and the sweep contracts by ``beta = gamma^P`` on the cycle
(``0.95^100 = 0.006``).  ``order="jacobi"`` computes every stage from the previous sweep's
values: the textbook operator, contracting by ``beta = gamma``.  For one stage both are the same.

Stopping rule (the accuracy guarantee)
--------------------------------------
Let ``S`` be the sweep operator and ``d = ||S V - V||_inf`` the sweep's residual.  ``S`` is a
``beta``-contraction on stage 0 and stage ``t``'s new value is ``gamma^(P-t)``-Lipschitz in stage
0's old one, which gives, for *any* ``V``,

    ||S V - V*||_inf  <=  gamma d / (1 - beta)        (beta = gamma^P backward, gamma Jacobi)

(for Jacobi/one stage this is the standard ``gamma/(1-gamma)`` bound).  Every method stops after
an optimal-operator sweep with ``d <= tol (1 - beta) / gamma``, so the returned value satisfies
``||V - V*||_inf <= tol``, where ``V*`` is the fixed point of the *discretised* Bellman equation,
unless that ``d`` is below what the value's dtype resolves (:func:`rounding_floor`, 16 ulps of
``max |V|``: large values in float32), where it stops at the floor and ``error_bound`` says what was reached;
the greedy policy is then ``2 gamma tol / (1 - gamma)``-optimal (Puterman, Thm 6.3.1).  The result
records the bound actually achieved (``error_bound``).  ``max_iter`` caps the number of
improvement sweeps; hitting it returns ``converged=False`` with the bound reached so far.

The three methods
-----------------
- ``vi``: repeat optimal sweeps.
- ``pi``: improvement sweep (greedy policy), then evaluate that policy to convergence
  (``spsolve`` for a one-stage tabular MDP, else fixed-policy sweeps until their residual is
  ``1e-3`` of the stopping threshold); stop on the rule above or when the policy repeats.
- ``gpi`` (modified policy iteration): improvement sweep, then ``eval_sweeps`` fixed-policy
  sweeps (cheap: one control per state), repeat.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from mpc.progress import progress_bar

from ._blas import single_threaded_blas

METHODS = ("vi", "pi", "gpi")


class StagedModel(Protocol):
    n_stages: int
    stage_shape: tuple[int, ...]
    gamma: float

    def next_stage(self, t: int) -> int: ...
    def backup(self, t: int, V_next: np.ndarray, out: Any = None) -> tuple[np.ndarray, np.ndarray]: ...
    def evaluator(self, policy: np.ndarray) -> Any: ...
    def initial_value(self) -> np.ndarray: ...


@dataclass
class SolveResult:
    """What a solver returns.  ``value`` and ``policy`` are ``(n_stages, *stage_shape)``."""

    value: np.ndarray
    policy: np.ndarray
    method: str
    gamma: float
    tol: float
    iterations: int  # improvement (optimal-operator) sweeps
    eval_sweeps: int  # fixed-policy sweeps (pi / gpi)
    residuals: list[float] = field(default_factory=list)  # d of each improvement sweep
    converged: bool = False
    error_bound: float = float("inf")  # guaranteed ||value - V*||_inf
    time_s: float = 0.0
    order: str = "backward"

    @property
    def residual(self) -> float:
        """The last improvement sweep's residual ``d`` (``inf`` before any)."""
        return self.residuals[-1] if self.residuals else float("inf")

    def summary(self) -> dict[str, Any]:
        """The solve's figures as plain data (a policy file stores them)."""
        return {
            "method": self.method,
            "gamma": self.gamma,
            "tol": self.tol,
            "iterations": self.iterations,
            "eval_sweeps": self.eval_sweeps,
            "residual": self.residual,
            "residuals": list(self.residuals),
            "converged": self.converged,
            "error_bound": self.error_bound,
            "solve_s": self.time_s,
            "order": self.order,
        }


# ----------------------------------------------------------------------------- a tabular MDP
@dataclass
class SparseMDP:
    """A tabular cost-minimising MDP in state-action form: row ``s * n_controls + a`` of ``P``
    (CSR, ``(n_states * n_controls, n_states)``) is the distribution of the next state, ``costs``
    the matching stage costs.  One stage leading to itself."""

    costs: np.ndarray
    P: sp.csr_matrix
    n_states: int
    n_controls: int
    gamma: float
    n_stages: int = 1
    cyclic: bool = True

    @classmethod
    def from_dense(cls, costs, P, gamma: float) -> SparseMDP:
        """From ``costs`` ``(n, m)`` and ``P`` ``(n, m, n)``."""
        costs = np.asarray(costs, float)
        P = np.asarray(P, float)
        n, m = costs.shape
        return cls(
            costs=costs.reshape(-1), P=sp.csr_matrix(P.reshape(n * m, n)), n_states=n, n_controls=m, gamma=float(gamma)
        )

    @property
    def stage_shape(self) -> tuple[int]:
        return (self.n_states,)

    def next_stage(self, t: int) -> int:
        return 0

    def initial_value(self) -> np.ndarray:
        return np.zeros((1, self.n_states))

    def q_values(self, V: np.ndarray) -> np.ndarray:
        return (self.costs + self.gamma * (self.P @ np.ravel(V))).reshape(self.n_states, self.n_controls)

    def backup(self, t: int, V_next: np.ndarray, out: Any = None):
        Q = self.q_values(V_next)
        a = Q.argmin(axis=1)
        val, pol = Q[np.arange(self.n_states), a], a.astype(np.int32)
        if out is None:
            return val, pol
        out[0][...], out[1][...] = val, pol
        return out

    def evaluator(self, policy: np.ndarray) -> _SparseEvaluator:
        return _SparseEvaluator(self, np.ravel(policy))

    def to_quantecon(self):
        """``(R, Q, beta, s_indices, a_indices)`` for ``quantecon.markov.DiscreteDP`` (rewards = -costs)."""
        s = np.repeat(np.arange(self.n_states), self.n_controls)
        a = np.tile(np.arange(self.n_controls), self.n_states)
        return -self.costs, self.P, self.gamma, s, a


class _SparseEvaluator:
    def __init__(self, mdp: SparseMDP, policy: np.ndarray):
        rows = np.arange(mdp.n_states) * mdp.n_controls + policy
        self.mdp = mdp
        self.P = mdp.P[rows]
        self.c = mdp.costs[rows]

    def evaluate(self, t: int, V_next: np.ndarray) -> np.ndarray:
        return self.c + self.mdp.gamma * (self.P @ np.ravel(V_next))

    def solve_exact(self) -> np.ndarray:
        A = sp.identity(self.mdp.n_states, format="csc") - self.mdp.gamma * self.P.tocsc()
        return spla.spsolve(A, self.c)[None]


# ----------------------------------------------------------------------------- sweeps
def _contraction(model: StagedModel, order: str) -> float:
    if order == "backward" and getattr(model, "cyclic", True):
        return model.gamma**model.n_stages
    return model.gamma


def _sweep(model: StagedModel, V: np.ndarray, order: str, update) -> tuple[np.ndarray, float]:
    """Stages ``t = P-1, ..., 0``, each ``V[t] = update(t, V_next)``; returns ``(new V, residual d)``.

    ``V_next`` is the next stage's value from this sweep (``backward``) or from the previous one
    (``jacobi``)."""
    old = V if order == "jacobi" else None
    V = V.copy()
    d = 0.0
    for t in range(model.n_stages - 1, -1, -1):  # a loop over stages (100), each vectorised
        src = old if old is not None else V
        new = update(t, src[model.next_stage(t)])
        d = max(d, float(np.max(np.abs(new - V[t]))))
        V[t] = new
    return V, d


def control_dtype(model: Any) -> np.dtype:
    """The smallest unsigned integer type that holds the model's control indices (:func:`dp.size.control_dtype`)."""
    from .size import control_dtype as smallest

    return smallest(int(getattr(model, "n_controls", 2**16)))


def optimal_sweep(model: StagedModel, V: np.ndarray, order: str = "backward") -> tuple[np.ndarray, np.ndarray, float]:
    """One sweep of the optimal operator; returns ``(new V, greedy policy, residual d)``."""
    pol = np.empty(V.shape, dtype=control_dtype(model))

    def update(t, V_next):
        new, pol[t] = model.backup(t, V_next)
        return new

    V, d = _sweep(model, V, order, update)
    return V, pol, d


def policy_sweep(model: StagedModel, evaluator, V: np.ndarray, order: str = "backward") -> tuple[np.ndarray, float]:
    """One sweep of a fixed policy's operator ``T_pi``; returns ``(new V, residual)``."""
    return _sweep(model, V, order, evaluator.evaluate)


# ----------------------------------------------------------------------------- the solvers
def solve(
    model: StagedModel,
    method: str = "gpi",
    *,
    tol: float = 1e-2,
    max_iter: int = 200,
    eval_sweeps: int = 5,
    order: str = "backward",
    V0: np.ndarray | None = None,
    progress: bool | None = False,
) -> SolveResult:
    """Solve ``model`` so that ``||V - V*||_inf <= tol`` (the module docstring's stopping rule).

    A finite-horizon model (``cyclic = False``) is solved exactly by one backward sweep, whatever
    the method.  BLAS runs single-threaded meanwhile.

    Parameters
    ----------
    model
        A staged model: the tracking MDP (:class:`dp.model.GridMDP`) or a tabular one
        (:class:`SparseMDP`).
    method
        ``vi`` (value iteration), ``pi`` (policy iteration) or ``gpi`` (generalised, or modified,
        policy iteration).
    tol
        The guaranteed sup-norm accuracy of the returned value, ``> 0``.
    max_iter
        The most improvement sweeps; reaching it returns ``converged=False`` with the bound reached.
    eval_sweeps
        ``gpi``: fixed-policy sweeps per improvement.
    order
        ``backward`` (Gauss-Seidel over the stages, contracting by ``gamma^P`` on a cycle of ``P``) or
        ``jacobi`` (every stage from the previous sweep, contracting by ``gamma``).
    V0
        A starting value ``(n_stages, *stage_shape)``; ``None``: the model's initial value.
    progress
        Show a progress bar with the residual (stages on a finite horizon); None: when stderr is a terminal.

    Returns
    -------
    SolveResult
        The value, the greedy policy, the sweeps taken and ``error_bound``, the accuracy reached.

    Raises
    ------
    ValueError
        An unknown method or order, ``tol <= 0`` or ``max_iter < 1``.
    """
    if method not in METHODS:
        raise ValueError(f"unknown method {method!r}; use one of {', '.join(METHODS)}")
    if order not in ("backward", "jacobi"):
        raise ValueError(f"unknown order {order!r}; use 'backward' or 'jacobi'")
    if not tol > 0:
        raise ValueError(f"tol must be > 0, got {tol!r}")
    if int(max_iter) < 1:
        raise ValueError(f"max_iter must be >= 1, got {max_iter!r}")
    t0 = time.perf_counter()
    with single_threaded_blas():
        if not getattr(model, "cyclic", True):
            return backward_induction(model, t0, progress=progress)
        return _solve(model, method, tol, int(max_iter), int(eval_sweeps), order, V0, progress, t0)


def backward_induction(model: StagedModel, t0: float | None = None, progress: bool | None = False) -> SolveResult:
    """The exact solution of a finite-horizon model: one optimal sweep ``t = N-1, ..., 0`` from the
    terminal value, streamed into the result's arrays (see the module docstring)."""
    t0 = time.perf_counter() if t0 is None else t0
    V = model.initial_value()  # zeros and the terminal stage: the result's value array
    pol = np.empty((model.n_stages,) + tuple(model.stage_shape), dtype=control_dtype(model))
    bar = progress_bar(model.n_stages, "gpi solve (backward)", unit="stage", enabled=progress, leave=False)
    for t in range(model.n_stages - 1, -1, -1):  # a loop over stages, each one compiled backup
        model.backup(t, V[t + 1], out=(V[t], pol[t]))
        bar.update(1)
    bar.close()
    return SolveResult(
        value=V,
        policy=pol,
        method="backward",
        gamma=model.gamma,
        tol=0.0,
        iterations=1,
        eval_sweeps=0,
        residuals=[],
        converged=True,
        error_bound=0.0,
        time_s=time.perf_counter() - t0,
        order="backward",
    )


def _solve(model, method, tol, max_iter, eval_sweeps, order, V0, progress, t0) -> SolveResult:
    gamma = model.gamma
    beta = _contraction(model, order)
    threshold = tol * (1.0 - beta) / gamma
    V = (model.initial_value() if V0 is None else np.array(V0)).astype(getattr(model, "dtype", float), copy=True)
    bar = progress_bar(max_iter, f"gpi solve ({method})", unit="sweep", enabled=progress, leave=False)
    residuals: list[float] = []
    n_eval = 0
    converged = False
    pol = None
    it = 0
    for it in range(1, int(max_iter) + 1):  # noqa: B007 - the count is reported after the loop
        V, pol, d = optimal_sweep(model, V, order)
        residuals.append(d)
        if bar is not None:
            bar.update(1)
            bar.set_postfix(residual=f"{d:.3g}", bound=f"{gamma * d / (1 - beta):.3g}")
        if d <= max(threshold, rounding_floor(V)):
            converged = True
            break
        if method == "vi":
            continue
        ev = model.evaluator(pol)
        if method == "pi":
            if hasattr(ev, "solve_exact") and model.n_stages == 1:
                V = ev.solve_exact().astype(V.dtype)
                n_eval += 1
            else:
                # to convergence: 1e-3 of the stopping threshold, or the dtype's rounding level
                floor = rounding_floor(V)
                for _ in range(200):
                    V, de = policy_sweep(model, ev, V, order)
                    n_eval += 1
                    if de <= max(1e-3 * threshold, floor):
                        break
        else:
            for _ in range(int(eval_sweeps)):
                V, _ = policy_sweep(model, ev, V, order)
                n_eval += 1
    if bar is not None:
        bar.close()
    d = residuals[-1]
    assert pol is not None  # max_iter >= 1: at least one improvement sweep ran
    return SolveResult(
        value=V,
        policy=pol,
        method=method,
        gamma=gamma,
        tol=tol,
        iterations=it,
        eval_sweeps=n_eval,
        residuals=residuals,
        converged=converged,
        error_bound=gamma * d / (1.0 - beta),
        time_s=time.perf_counter() - t0,
        order=order,
    )


def rounding_floor(V: np.ndarray) -> float:
    """The smallest residual a sweep in ``V``'s dtype can resolve: 16 ulps of its largest value."""
    return 16 * float(np.finfo(V.dtype).eps) * float(np.max(np.abs(V)))
