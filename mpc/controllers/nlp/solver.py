"""The exact CEC's solvers: IPOPT's and fatrop's settings, what a solve returned, the deadline watch."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import casadi as ca
import numpy as np

from ..budget import AFTER_SOLVE_MS, DEADLINE_OVERHEAD_MS, ITERATION_MARGIN, Cut, now_ms

#: IPOPT's return statuses of a solve it trusts, and of one stopped by a limit of time (the deadline): the one
#: place its status text is read (:func:`solver_outcome`)
TRUSTED_STATUSES = {"Solve_Succeeded", "Solved_To_Acceptable_Level"}
DEADLINE_STATUSES = {"Maximum_WallTime_Exceeded", "Maximum_CpuTime_Exceeded", "User_Requested_Stop"}
#: a solve cut by the deadline whose iterate meets every constraint to this is used as the step's plan
FEASIBLE_TOL = 1e-6


class DeadlineWatch(ca.Callback):
    """IPOPT's iteration callback in deadline mode: asks IPOPT to stop (``User_Requested_Stop``) once the
    next iteration is not expected to fit, judged by the last one's wall time (IPOPT's own
    ``max_wall_time`` stops only after an iteration has crossed it)."""

    def __init__(self, time_left_ms: Any, n_x: int, n_g: int):
        ca.Callback.__init__(self)
        self.time_left_ms, self._n_x, self._n_g = time_left_ms, n_x, n_g  # the clock it reads (ms left)
        self.last = 0.0  # now_ms() of the solve's start, then of the last iteration
        self.after_ms = AFTER_SOLVE_MS  # what the step needs after IPOPT stops
        self.construct("deadline_watch", {})

    def get_n_in(self):
        return ca.nlpsol_n_out()

    def get_n_out(self):
        return 1

    def get_name_in(self, i):
        return ca.nlpsol_out(i)

    def get_name_out(self, i):
        return "ret"

    def get_sparsity_in(self, i):
        n = {"x": self._n_x, "lam_x": self._n_x, "g": self._n_g, "lam_g": self._n_g, "f": 1}.get(ca.nlpsol_out(i))
        return ca.Sparsity(0, 0) if n is None else ca.Sparsity.dense(n, 1)

    def has_eval_buffer(self):
        return True  # the iterate is not read: no conversions

    def eval_buffer(self, arg, res):
        now = now_ms()
        iteration_ms, self.last = now - self.last, now
        stop = self.time_left_ms() + DEADLINE_OVERHEAD_MS < ITERATION_MARGIN * iteration_ms + self.after_ms
        np.frombuffer(res[0], dtype=np.float64)[0] = float(stop)
        return 0


@dataclass(frozen=True)
class NLPSolve:
    """What one NLP solve gave."""

    status: str  #: the solver's status, or what was done instead (the step's status text builds on it)
    iterations: int  #: solver iterations (0: not started)
    solution: tuple | None  #: ``(x, lam_x, lam_g)``, or None where it is not to be used
    objective: float = float("nan")  #: the NLP's objective at ``solution``
    cut: Cut | None = None  #: the deadline stopped the solve (or left no time to start it)
    capped: bool = False  #: a candidate's iterate returned at ``candidate_iters``


def solver_status(stats: dict) -> str:
    """IPOPT's status word; fatrop's integer code mapped onto the same words where it succeeded."""
    status = stats.get("return_status", "unknown")
    if isinstance(status, str):
        return status
    return "Solve_Succeeded" if stats.get("success") else f"fatrop_status_{status}"


def solver_outcome(stats: dict) -> tuple[bool, bool]:
    """``(trusted, stopped by a time limit)`` of a solve's statistics: the one place the solver's status
    text is read (IPOPT reports its outcome as a word; fatrop as a success flag, and is never stopped by time)."""
    status = solver_status(stats)
    return status in TRUSTED_STATUSES, status in DEADLINE_STATUSES


def solver_options(options: Any, equality: list[bool]) -> dict[str, Any]:
    """CasADi's ``nlpsol`` settings for ``options.plugin`` (``"ipopt"`` or ``"fatrop"``) with the controller's
    ``nlp_max_iter`` and ``nlp_tol``; ``equality``: which constraint rows are equalities (fatrop's structure detection).

    Parameters
    ----------
    options : NLPOptions
        The controller's options (``plugin``, ``nlp_max_iter``, ``nlp_tol``).
    equality : list of bool
        One flag per constraint row of the NLP (:attr:`TrackingNLP.equality`).

    Returns
    -------
    dict
        The settings, the plugin's own under its name.
    """
    common = {"print_time": False, "error_on_fail": False}
    if options.plugin == "fatrop":
        return {
            **common,
            "structure_detection": "auto",
            "equality": equality,
            "fatrop": {"print_level": 0, "max_iter": options.nlp_max_iter, "tol": options.nlp_tol, "mu_init": 1e-3},
        }
    return {
        **common,
        "ipopt": {
            "print_level": 0,
            "sb": "yes",
            "max_iter": options.nlp_max_iter,
            "tol": options.nlp_tol,
            "acceptable_tol": 1e-4,
            "warm_start_init_point": "yes",
            "warm_start_bound_push": 1e-6,
            "warm_start_mult_bound_push": 1e-6,
            "mu_init": 1e-3,
            # the adaptive barrier takes fewer iterations from a warm start; the problem is
            # well scaled, so IPOPT's and MUMPS's scaling passes cost time and buy nothing
            # (measured: docs/design.md)
            "mu_strategy": "adaptive",
            "nlp_scaling_method": "none",
            "mumps_permuting_scaling": 0,
            "mumps_scaling": 0,
        },
    }
