"""The GPI controller: a solved grid policy used from the continuous error.

At step ``k`` with state ``x`` the controller forms ``e = Scenario.error(x, k)`` and ``t = k mod P``.

``mode="lookahead"`` (default) takes the best control of a one-step look-ahead over a finer
control set ``U_f`` (``lookahead_v x lookahead_w``, default 21 x 21, uniform over the bounds):

    u = argmin_{u in U_f}  l(0, u) + C_exit * excess(m) + gamma * I[B V_{t+1}](m),   m = m(t, e, u)

the same Bellman right-hand side the solver used (noise kernel ``B``, multilinear
interpolation ``I``), with ``m`` from :func:`mpc.dynamics.error_step` at the continuous error;
the control-independent part of the stage cost is dropped.  ``mode="lookup"`` applies the
stored greedy control of the nearest grid node.  Look-ahead tracks better (it is not limited
to the coarse control grid and does not snap the error to a node), so it is the default:
on the default scenario, seed 10, default preset, it scores final_error 101.7, RMS 0.216 m,
cost 673 against lookup's 101.6 / 0.223 m / 694, at 0.3 ms a step against 0.05 ms.

The policy comes from ``policy=FILE.npz`` (refused if solved for another scenario), else from
the cache of solves (:func:`dp.policy.cached_solve`), solving once if needed with ``preset``
(or the grid given by ``grid``, a dict of :class:`dp.grid.GridSpec` fields), ``gamma``,
``method`` and ``tol``.
"""
from __future__ import annotations

import json
from typing import Any

import numpy as np

from mpc.controllers.base import Controller, Decision, OptionError
from mpc.geometry import wrap_angle
from mpc.scenario import Scenario

from ._blas import single_threaded_blas
from .grid import GridError, GridSpec, control_grid, interpolate, preset
from .policy import Policy, PolicyFileError, cached_solve, load_policy
from .solvers import METHODS
from .transitions import ModelOptions, apply_kernels, next_mean, noise_kernels, period_of

MODES = ("lookahead", "lookup")


def _as_bool(name: str, v: Any) -> bool:
    if isinstance(v, bool):
        return v
    if isinstance(v, str) and v.lower() in ("1", "true", "yes", "on", "0", "false", "no", "off"):
        return v.lower() in ("1", "true", "yes", "on")
    if isinstance(v, (int, np.integer)) and v in (0, 1):
        return bool(v)
    raise OptionError(f"gpi: option {name} must be true or false, got {v!r}")


class GPIController(Controller):
    """Generalised policy iteration on a grid of the error state, applied by look-ahead or lookup."""

    name = "gpi"
    options = {
        "policy": None,           # path to a policy .npz; None: solve or reuse the cache
        "mode": "lookahead",      # "lookahead" | "lookup"
        "preset": "default",      # grid preset when solving (see dp.grid.PRESETS)
        "grid": None,             # dict (or JSON string) of GridSpec fields overriding the preset
        "gamma": 0.95,
        "method": "gpi",          # "vi" | "pi" | "gpi"
        "tol": 1e-2,              # guaranteed ||V - V*||_inf of the solve
        "collision_penalty": 100.0,
        "exit_penalty": 100.0,
        "lookahead_v": 21,        # finer control set of the look-ahead
        "lookahead_w": 21,
        "cache": True,            # reuse / store solves in the cache
        "progress": False,
    }

    def __init__(self, scenario: Scenario, **options: Any):
        super().__init__(scenario, **options)
        s = self.settings
        mode = str(s["mode"])
        if mode not in MODES:
            raise OptionError(f"gpi: mode must be one of {', '.join(MODES)}, got {mode!r}")
        method = str(s["method"])
        if method not in METHODS:
            raise OptionError(f"gpi: method must be one of {', '.join(METHODS)}, got {method!r}")
        self.mode = mode
        try:
            self.P = period_of(scenario)
            if s["policy"]:
                pol = load_policy(s["policy"], scenario)
                self.from_cache = False
            else:
                grid = preset(str(s["preset"]))
                over = s["grid"]
                if isinstance(over, str):
                    over = json.loads(over)
                if over:
                    grid = GridSpec.from_dict({**grid.to_dict(), **dict(over)})
                model = ModelOptions(gamma=float(s["gamma"]), collision_penalty=float(s["collision_penalty"]),
                                     exit_penalty=float(s["exit_penalty"]))
                pol, self.from_cache = cached_solve(scenario, grid, model, method=method, tol=float(s["tol"]),
                                                    progress=_as_bool("progress", s["progress"]),
                                                    use_cache=_as_bool("cache", s["cache"]))
        except (GridError, PolicyFileError, json.JSONDecodeError, TypeError) as exc:
            raise OptionError(f"gpi: {exc}") from exc
        self.load(pol)
        nv, nw = int(s["lookahead_v"]), int(s["lookahead_w"])
        if nv < 2 or nw < 2:
            raise OptionError("gpi: lookahead_v and lookahead_w must be >= 2")
        self.fine_controls = control_grid(scenario, nv, nw)
        self.fine_control_cost = self.cost.stage(np.zeros(3), self.fine_controls)

    def load(self, policy: Policy) -> None:
        """Use ``policy`` (checked against this controller's scenario)."""
        policy.check_scenario(self.scenario)
        self.policy = policy
        self.grid = policy.grid
        self.gamma = policy.gamma
        self.axes = (self.grid.theta_axis, self.grid.x_axis, self.grid.y_axis)
        self.controls = self.grid.controls(self.scenario)
        # W_t = B V_t for every stage, once: the look-ahead interpolates it
        kernels = noise_kernels(self.scenario, self.grid, policy.model.noise_cutoff)
        with single_threaded_blas():
            self.W = np.stack([apply_kernels(kernels, policy.value[t].astype(np.float64)) for t in range(self.P)])

    # ------------------------------------------------------------------ the control law
    def solve(self, k: int, x: np.ndarray) -> Decision:
        e = self.scenario.error(x, k)
        t = k % self.P
        if self.mode == "lookup":
            node = tuple(int(np.argmin(np.abs(wrap_angle(ax.nodes - v) if ax.periodic else ax.nodes - v)))
                         for ax, v in zip(self.axes, (e[2], e[0], e[1])))
            a = int(self.policy.policy[(t,) + node])
            return Decision(u=self.controls[a].copy(), status="lookup", extras={"t": t, "node": node})
        U = self.fine_controls
        m = next_mean(self.scenario, k, e, U)
        ax_th, ax_x, ax_y = self.axes
        exit_cost = self.policy.model.exit_penalty * (ax_x.excess(m[:, 0]) + ax_y.excess(m[:, 1]))
        future = interpolate(self.W[(t + 1) % self.P], self.axes, m[:, [2, 0, 1]])
        q = self.fine_control_cost + exit_cost + self.gamma * future
        i = int(np.argmin(q))
        return Decision(u=U[i].copy(), status="lookahead", extras={"t": t, "q": float(q[i])})

