"""The metrics of docs/problem.md, computed from a run's arrays.

For states ``x[0..N]`` and references ``r[0..N]``:

- ``final_error = sum_{k<N} ||(p[k+1] - r_xy(k), wrap(theta[k+1] - alpha(k)))||`` (the course's
  figure: next state against the current reference);
- ``rms_position_error = sqrt(mean_{k=1..N} ||p[k] - r_xy(k)||^2)``;
- ``max_position_error = max_{k=1..N} ||p[k] - r_xy(k)||``;
- ``closed_loop_cost = sum_{k<N} l(e[k], u[k])``, undiscounted, no terminal term;
- ``min_clearance`` (signed distance to the free-space boundary) and ``collisions``
  (visited states outside the free space, ``x[1..N]``; the start is validated separately).
"""

from __future__ import annotations

import numpy as np

from .cost import TrackingCost
from .geometry import wrap_angle
from .scenario import Scenario


def final_error(states: np.ndarray, refs: np.ndarray) -> float:
    """``sum_{k<N} ||(p[k+1] - r_xy(k), wrap(theta[k+1] - alpha(k)))||``: next state against current reference."""
    d = states[1:] - refs[:-1]
    d[:, 2] = wrap_angle(d[:, 2])
    return float(np.linalg.norm(d, axis=1).sum())


def position_errors(states: np.ndarray, refs: np.ndarray) -> np.ndarray:
    """``||p[k] - r(k)||`` for ``k = 0..N``."""
    return np.linalg.norm(states[:, :2] - refs[:, :2], axis=1)


def step_time_stats(step_ms: np.ndarray) -> dict[str, float]:
    """``median``, ``p95``, ``max`` and ``mean`` of step times (NaN for none)."""
    t = np.asarray(step_ms, dtype=float)
    if t.size == 0:
        return {"median": float("nan"), "p95": float("nan"), "max": float("nan"), "mean": float("nan")}
    return {
        "median": float(np.median(t)),
        "p95": float(np.percentile(t, 95)),
        "max": float(t.max()),
        "mean": float(t.mean()),
    }


def compute_metrics(scenario: Scenario, states: np.ndarray, refs: np.ndarray, controls: np.ndarray) -> dict:
    """The tracking metrics of one run (no timing), from its arrays alone.

    Parameters
    ----------
    scenario
        Gives the cost weights and the free space.
    states
        ``x[0..N]``, ``(N + 1, 3)``.
    refs
        ``r[0..N]``, ``(N + 1, 3)``.
    controls
        ``u[0..N-1]``, ``(N, 2)``.

    Returns
    -------
    dict
        ``final_error``, ``rms_position_error``, ``max_position_error``, ``closed_loop_cost``,
        ``min_clearance`` and ``collisions``, as the module docstring defines them.
    """
    cost = TrackingCost.from_weights(scenario.cost)
    err = states - refs
    err[:, 2] = wrap_angle(err[:, 2])
    pos = position_errors(states, refs)[1:]
    clearance = scenario.clearance(states[1:, :2])
    return {
        "final_error": final_error(states, refs),
        "rms_position_error": float(np.sqrt(np.mean(pos**2))),
        "max_position_error": float(pos.max()),
        "closed_loop_cost": float(cost.stage(err[:-1], controls).sum()),
        "min_clearance": float(clearance.min()),
        "collisions": int((clearance < 0).sum()),
    }
