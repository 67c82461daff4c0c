"""The yardstick: the noise-free whole-run optimum, all ``steps`` controls in one IPOPT NLP.

It is :class:`~mpc.controllers.nlp.TrackingNLP` with ``T = steps``, solved once
from ``x_0``.  Choices, each made so that its objective *is* the
``closed_loop_cost`` metric of a run:

- **no terminal cost** by default (``closed_loop_cost`` has none; ``terminal=True`` adds it);
- **undiscounted** (``gamma = 1``), as ``closed_loop_cost`` is;
- the same constraints as the CEC (obstacles inflated by the scenario's
  ``safety_margin``, the box shrunk by it, L1-penalised slacks), so every
  noise-free closed loop that respects the margin is feasible for it.

The NLP is non-convex.  It is initialised on the reference (zero error) with the
reference's feedforward controls, and the heading window is the *unwrapped*
one (``Scenario.reference_window``): with the raw heading, which jumps by
``2 pi``, IPOPT converges to a much worse local optimum (``heading="raw"``
reproduces that; docs/design.md).  IPOPT's status is reported; a local optimum is all IPOPT
promises, so "lower bound" holds up to that.

The optimal controls are replayed through :func:`~mpc.simulate.simulate` (no
noise), so the result is an ordinary :class:`~mpc.simulate.RunResult` with the
same metrics, files and plots as any run.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any

import casadi as ca
import numpy as np

from .controllers.base import Controller, Decision
from .controllers.nlp import TRUSTED_STATUSES, TrackingNLP
from .controllers.warmstart import feedforward_guess, window_error
from .scenario import Scenario
from .simulate import RunResult, simulate

HEADINGS = ("unwrapped", "raw")


@dataclass(frozen=True)
class OracleSettings:
    terminal: bool = False  # add the CEC's terminal cost at the end of the run
    heading: str = "unwrapped"  # "raw": the wrapped reference heading (finds a worse local optimum)
    max_iter: int = 3000
    tol: float = 1e-8
    slack_penalty: float = 1e3

    def __post_init__(self):
        if self.heading not in HEADINGS:
            raise ValueError(f"heading: must be one of {', '.join(HEADINGS)}, got {self.heading!r}")


@dataclass
class OracleResult:
    """The whole-run optimum: IPOPT's verdict and the replayed noise-free run."""

    result: RunResult
    status: str
    iterations: int
    objective: float  # IPOPT's objective (closed_loop_cost + slack penalty [+ terminal])
    slack: float  # total constraint violation the slacks absorbed (0: hard constraints hold)
    solve_time_s: float
    settings: OracleSettings

    @property
    def ok(self) -> bool:
        return self.status in TRUSTED_STATUSES

    @property
    def cost(self) -> float:
        """``closed_loop_cost`` of the optimal controls (the yardstick)."""
        return float(self.result.metrics["closed_loop_cost"])

    def summary(self) -> dict[str, Any]:
        """The run's ``summary.json`` object plus IPOPT's report."""
        return {
            **self.result.summary(),
            "horizon": self.result.steps,
            "ipopt_status": self.status,
            "ok": self.ok,
            "iterations": self.iterations,
            "objective": self.objective,
            "slack": self.slack,
            "solve_time_s": self.solve_time_s,
            "terminal_cost": self.settings.terminal,
            "initial_heading": self.settings.heading,
        }


class _Replay(Controller):
    """Plays back a fixed control sequence; its plan is the rest of the optimal trajectory."""

    name = "oracle"

    def __init__(self, scenario: Scenario, controls: np.ndarray, states: np.ndarray):
        super().__init__(scenario)
        self.controls, self.states = controls, states

    def solve(self, k: int, x: np.ndarray) -> Decision:
        return Decision(u=self.controls[k].copy(), plan=self.states[k:])


def solve_oracle(scenario: Scenario, settings: OracleSettings = OracleSettings()) -> OracleResult:
    """Solve the noise-free whole-run problem of ``scenario`` (``scenario.steps`` controls)."""
    sc = scenario.replace(cost={"gamma": 1.0})
    N = sc.steps
    problem = TrackingNLP(sc, N, terminal=settings.terminal, slack_penalty=settings.slack_penalty)
    solver = ca.nlpsol(
        "oracle",
        "ipopt",
        problem.nlp(),
        {
            "print_time": False,
            "expand": True,
            "error_on_fail": False,
            "ipopt": {"print_level": 0, "sb": "yes", "max_iter": settings.max_iter, "tol": settings.tol},
        },
    )
    if settings.heading == "unwrapped":
        window = sc.reference_window(0, N + 1)
    else:
        window = sc.reference_at(np.arange(N + 1))
    e0 = window_error(sc.start, window)
    _, U0 = feedforward_guess(sc, e0, window)
    E0 = np.zeros((N + 1, 3))
    E0[0] = e0
    t0 = time.perf_counter()
    sol = solver(
        x0=problem.pack(E0, U0),
        p=problem.params(e0, window),
        lbx=problem.lbx,
        ubx=problem.ubx,
        lbg=problem.lbg,
        ubg=problem.ubg,
    )
    solve_time = time.perf_counter() - t0
    stats = solver.stats()
    E, U, S = problem.unpack(np.asarray(sol["x"]).ravel())
    U = np.clip(U, sc.limits.u_min, sc.limits.u_max)  # interior-point iterates may overshoot by ~1e-9
    run = simulate(scenario, _Replay(scenario, U, E + window), noise=False, record_plans=True)
    return OracleResult(
        result=run,
        status=str(stats.get("return_status", "unknown")),
        iterations=int(stats.get("iter_count", -1)),
        objective=float(sol["f"]),
        slack=float(np.maximum(S, 0.0).sum()),
        solve_time_s=solve_time,
        settings=settings,
    )
