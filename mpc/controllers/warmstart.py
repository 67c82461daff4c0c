"""Warm starts shared by the receding-horizon controllers (numpy only: no casadi, no QP solver).

At step ``k`` an MPC plans errors ``E = (e_0..e_T)`` and controls ``U = (u_0..u_{T-1})``
against the reference window ``r_0..r_T = Scenario.reference_window(k, T + 1)`` (heading
unwrapped), starting from the measured error (:func:`window_error`)::

    e_0 = (p - r_0,xy,  wrap(theta - r_0,theta))

**Cold start** (:func:`feedforward_guess`): the reference's own velocities, clipped to the
control bounds and rolled out through the error dynamics (:func:`rollout`)::

    u_t = clip( (||r_{t+1,xy} - r_{t,xy}||,  r_{t+1,theta} - r_{t,theta}) / dt )
    e_{t+1} = f(e_t + r_t, u_t) - r_{t+1}                 (mpc.dynamics.error_step)

**Warm start**: the last plan one step later (:func:`shift_plan`: stage ``t + 1`` becomes
stage ``t``, the last stage repeated), anchored at the new measured error
(:func:`reanchor_plan`): the next window's heading is unwrapped from a new origin, so the
plan's headings move by the multiple of ``2 pi`` that keeps them continuous with ``e_0``.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

from ..dynamics import error_step, unicycle_rollout
from ..geometry import wrap_angle
from ..scenario import Scenario


def window_error(x: ArrayLike, window: np.ndarray) -> np.ndarray:
    """The error of state ``x`` against the first sample of a reference window (heading wrapped)."""
    e = np.asarray(x, dtype=float) - window[0]
    e[2] = wrap_angle(e[2])
    return e


def feedforward_guess(scenario: Scenario, e0: np.ndarray, window: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """A cold start ``(E (T+1, 3), U (T, 2))``: the reference's own velocities (clipped), rolled out from ``e0``."""
    d = np.diff(window, axis=0)
    u = np.column_stack([np.linalg.norm(d[:, :2], axis=1), d[:, 2]]) / scenario.dt
    u = np.clip(u, scenario.limits.u_min, scenario.limits.u_max)
    return rollout(scenario, e0, u, window), u


def rollout(scenario: Scenario, e0: np.ndarray, U: np.ndarray, window: np.ndarray) -> np.ndarray:
    """The errors ``(len(U) + 1, 3)`` that the controls ``U`` give from ``e0`` along ``window``."""
    E = np.empty((len(U) + 1, 3))
    E[0] = e0
    for t in range(len(U)):  # a recursion (each state needs the previous one); cold starts only
        E[t + 1] = error_step(E[t], U[t], window[t], window[t + 1], scenario.dt)
    return E


def applied_plan(e0: np.ndarray, U: np.ndarray, window: np.ndarray, dt: float) -> np.ndarray:
    """The errors ``(len(U) + 1, 3)`` of the controls ``U`` from the measured ``e0`` along ``window`` (heading
    unwrapped): :func:`rollout`'s recursion in closed form (:func:`mpc.dynamics.unicycle_rollout` from the world
    state ``e0 + r_0``, minus the window), for the plan that starts with a control a shield applied instead."""
    x0 = np.asarray(e0, dtype=float) + window[0]
    return unicycle_rollout(x0, U, dt) - window


def shift_plan(plan: np.ndarray) -> np.ndarray:
    """The plan one step later, same length: rows ``1..`` then the last row again (a new array).

    Works on any stage-indexed array: states, controls, slacks, or the index arrays
    that pick a solver's variables and rows stage by stage.
    """
    return np.concatenate([plan[1:], plan[-1:]])


def reanchor_plan(E: np.ndarray, e0: np.ndarray) -> np.ndarray:
    """Anchor a plan shifted by one step at the measured error ``e0``, in place.

    The new reference window's heading is unwrapped from a new origin, so the
    plan's ``e_theta`` is moved by the multiple of ``2 pi`` that keeps it
    continuous with ``e0``; then ``E[0] = e0``.
    """
    turns = round(float(E[0, 2] - e0[2]) / (2 * np.pi))
    if turns:
        E[:, 2] -= 2 * np.pi * turns
    E[0] = e0
    return E
