"""The GPI controller: a solved grid policy used from the continuous error.

At step ``k`` with state ``x`` the controller forms ``e = Scenario.error(x, k)`` and the policy
stage ``t`` (:meth:`GPIController.stages`: ``k mod P`` on a periodic reference, ``k`` on a
finite horizon, where steps past ``N`` reuse the last stage and say so in ``extras``).

``mode="lookahead"`` (default) takes the best control of a one-step look-ahead over a finer
control set ``U_f`` (``lookahead_v x lookahead_w``, default 21 x 21, uniform over the bounds):

    u = argmin_{u in U_f}  l(0, u) + C_exit * excess(m) + F(m_xy + r_{k+1}) + gamma * I[B V_{t+1}](m)

with ``m = m(t, e, u)`` from :func:`mpc.dynamics.error_step` at the continuous error: the same
Bellman right-hand side the solver used (noise kernel ``B``, multilinear interpolation ``I``,
collision term ``F`` of :mod:`dp.collision`, analytic at the continuous mean, with the default
``collision_model = "next"``, the scheduled movers at ``t_{k+1}`` and ``t_{k+1/2}`` in it);
the control-independent part of the stage cost is dropped.  ``mode="lookup"`` applies the
stored greedy control of the nearest grid node.  Look-ahead is the default: it is not limited
to the coarse control grid and does not snap the error to a node.

Every decision's ``extras`` holds ``off_grid`` (the error lies beyond the position axes) and
``off_grid_m`` (by how far, metres); the simulator records ``off_grid`` per step.

The policy comes from ``policy=FILE.npz`` (refused if solved for another scenario or horizon),
else from the cache of solves (:func:`dp.policy.cached_solve`), solving once if needed for the
scenario's horizon (:func:`dp.model.horizon_of`) with ``preset`` (or the grid given by ``grid``,
a dict of :class:`dp.grid.GridSpec` fields), the model options and ``method``/``tol``.  The
options are :class:`GPIOptions`.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from mpc.controllers.base import Controller, Decision
from mpc.controllers.shield import ShieldOptions
from mpc.errors import GridError, OptionError, PolicyFileError
from mpc.geometry import wrap_angle
from mpc.options import option
from mpc.scenario import Scenario

from ._blas import single_threaded_blas
from .collision import CollisionTerm
from .grid import GridSpec, control_grid, interpolate, preset
from .model import (
    COLLISION_MODELS,
    DEFAULT_COLLISION_PENALTY,
    DEFAULT_CONTACT_PENALTY,
    DEFAULT_EXIT_PENALTY,
    DEFAULT_GAMMA,
    ModelOptions,
    apply_kernels,
    check_model,
    next_mean,
    noise_kernels,
)
from .policy import Policy, cached_solve, load_policy
from .size import check_size
from .solvers import METHODS

MODES = ("lookahead", "lookup")


@dataclass(frozen=True)
class GPIOptions(ShieldOptions):
    """The gpi controller's options (``--opt KEY=VALUE``)."""

    GROUP: ClassVar[str] = "GPI"
    #: the old name, read with a warning until 0.3.0 (``tol`` is the NLP's nlp_tol too)
    ALIASES: ClassVar[dict[str, str]] = {"tol": "value_tol"}

    policy: str | None = option(None, "policy file (.npz) to use; none: solve, or reuse the cache")
    mode: str = option(
        "lookahead", "lookahead: one-step look-ahead through the value; lookup: stored control", choices=MODES
    )
    preset: str = option("default", "grid preset when solving (dp.grid.PRESETS)")
    grid: dict | str | None = option(None, "GridSpec fields overriding the preset: a dict or its JSON text")
    gamma: float = option(DEFAULT_GAMMA, "discount in (0, 1]; 1 only on a finite horizon (non-periodic reference)")
    method: str = option("gpi", "solver: vi, pi or gpi", choices=METHODS)
    value_tol: float = option(1e-2, "guaranteed sup-norm accuracy ||V - V*|| of the solve", minimum=0.0, exclusive=True)
    collision_penalty: float = option(
        DEFAULT_COLLISION_PENALTY, "cost of a grid state within the safety margin", minimum=0.0
    )
    exit_penalty: float = option(
        DEFAULT_EXIT_PENALTY, "cost per metre the mean next error leaves the grid", minimum=0.0
    )
    contact_penalty: float = option(
        DEFAULT_CONTACT_PENALTY, "expected cost of leaving the free space (collision_model next)", minimum=0.0
    )
    collision_model: str = option(
        "next", "next: expected penalty at the mean next position; node: at grid nodes", choices=COLLISION_MODELS
    )
    lookahead_v: int = option(21, "speeds in the look-ahead's control set", minimum=2)
    lookahead_w: int = option(21, "turn rates in the look-ahead's control set", minimum=2)
    cache: bool = option(True, "reuse and store solves in the cache ($MPC_TRACK_CACHE)")
    progress: bool | None = option(
        None, "where a solve is needed: its size, then a progress bar (default: when stderr is a terminal)"
    )

    def validate(self) -> None:
        super().validate()
        self.inert(("lookahead_v", "lookahead_w"), self.mode == "lookahead", "with mode=lookup", "use mode=lookahead")
        solving = ("preset", "grid", "gamma", "method", "value_tol")
        penalties = ("collision_penalty", "exit_penalty", "contact_penalty", "collision_model")
        self.inert(
            solving + penalties, not self.policy, "with a policy file (the file's solve decides it)", "drop policy"
        )

    def grid_spec(self) -> GridSpec:
        """The preset with ``grid``'s overrides (raises GridError naming a bad field)."""
        grid = preset(self.preset)
        over = self.grid
        if isinstance(over, str):
            try:
                over = json.loads(over)
            except json.JSONDecodeError as exc:
                raise OptionError(f"gpi: grid: not JSON ({exc})") from None
        if over:
            if not isinstance(over, dict):
                raise OptionError(f"gpi: grid: must be a dict of GridSpec fields, got {over!r}")
            grid = GridSpec.from_dict({**grid.to_dict(), **over})
        return grid

    def solved_policy(self, scenario: Scenario, owner: str = "gpi", shield: bool = False) -> tuple[Policy, bool]:
        """The policy these options name for ``scenario``: the file ``policy`` (refused if solved for another
        scenario or horizon), else the cached solve (solving once if needed); ``(policy, from_cache)``.
        Bad grids, files and models, and a solve (with ``shield``, and the shield's tables) too large for the
        memory available (:func:`dp.size.check_size`), raise :class:`~mpc.errors.OptionError` naming ``owner``."""
        try:
            if self.policy:
                return load_policy(self.policy, scenario), False
            grid, model = self.grid_spec(), self.model_options()
            horizon = check_model(scenario, grid, model)
            if shield:
                check_size(scenario, grid, horizon, shield=True)
            return cached_solve(
                scenario,
                grid,
                model,
                method=self.method,
                tol=self.value_tol,
                progress=self.progress,
                use_cache=self.cache,
            )
        except (GridError, PolicyFileError, TypeError) as exc:
            raise OptionError(f"{owner}: {exc}") from exc

    def model_options(self) -> ModelOptions:
        return ModelOptions(
            gamma=self.gamma,
            collision_penalty=self.collision_penalty,
            exit_penalty=self.exit_penalty,
            collision_model=self.collision_model,
            contact_penalty=self.contact_penalty,
        )


def blurred_stages(kernels, values: np.ndarray) -> np.ndarray:
    """``W_t = B V_t`` of every stage ``(n_values, n_theta, n_x, n_y)``, in ``values``' float type, filled stage by
    stage into one array (no per-stage list to stack)."""
    W = np.empty(values.shape, dtype=values.dtype)
    with single_threaded_blas():
        for t in range(len(values)):  # a loop over stages, each three small products
            W[t] = apply_kernels(kernels, values[t])
    return W


class GPIController(Controller):
    """Generalised policy iteration on a grid of the error state, applied by look-ahead or lookup.

    Building the controller loads its policy: the file ``policy``, else the cached solve for the
    scenario, solving it once where the cache has none (:func:`dp.policy.cached_solve`; seconds for
    the default grid).

    Parameters
    ----------
    scenario
        The problem; a periodic reference gives the infinite-horizon policy, any other the run's
        finite horizon.
    **options
        :class:`GPIOptions` fields as keywords.

    Raises
    ------
    OptionError
        A bad option, grid or policy file (solved for another scenario or horizon, truncated, or of
        another format version).
    """

    name = "gpi"
    Options = GPIOptions
    options: GPIOptions
    recorded_extras = ("off_grid",)

    def __init__(self, scenario: Scenario, **options: Any):
        super().__init__(scenario, **options)
        o = self.options
        self.mode = o.mode
        pol, self.from_cache = o.solved_policy(scenario, self.name)
        self.load(pol)
        self.fine_controls = control_grid(scenario, o.lookahead_v, o.lookahead_w)
        self.fine_control_cost = self.cost.stage(np.zeros(3), self.fine_controls)

    def load(self, policy: Policy) -> None:
        """Use ``policy`` (checked against this controller's scenario)."""
        policy.check_scenario(self.scenario)
        self.policy = policy
        self.horizon = policy.horizon
        self.grid = policy.grid
        self.gamma = policy.gamma
        self.axes = (self.grid.theta_axis, self.grid.x_axis, self.grid.y_axis)
        self.controls = self.grid.controls(self.scenario)
        # W_t = B V_t for every stage, once (float32, as V): the look-ahead interpolates it
        model = policy.model
        self.collision = (
            CollisionTerm(self.scenario, model.collision_penalty, model.contact_penalty)
            if model.collision_model == "next"
            else None
        )
        kernels = noise_kernels(self.scenario, self.grid, model.noise_cutoff)
        self.W = blurred_stages(kernels, policy.value)

    def stages(self, k: int) -> tuple[int, int]:
        """``(t, t_next)``: the policy stage of step ``k`` and the value stage after it.  Periodic:
        ``k mod P``; finite: ``k``, and past the horizon the last stage (the terminal value next)."""
        S = self.horizon.stages
        if self.horizon.periodic:
            return k % S, (k + 1) % S
        t = min(k, S - 1)
        return t, t + 1

    # ------------------------------------------------------------------ the control law
    def solve(self, k: int, x: np.ndarray) -> Decision:
        e = self.scenario.error(x, k)
        t, t_next = self.stages(k)
        _, ax_x, ax_y = self.axes
        off_grid = float(ax_x.excess(e[0]) + ax_y.excess(e[1]))
        extras = {"t": t, "off_grid": off_grid > 0.0, "off_grid_m": off_grid}
        if not self.horizon.periodic and k >= self.horizon.stages:
            extras["past_horizon"] = True
        if self.mode == "lookup":
            node = tuple(
                int(np.argmin(np.abs(wrap_angle(ax.nodes - v) if ax.periodic else ax.nodes - v)))
                for ax, v in zip(self.axes, (e[2], e[0], e[1]), strict=True)
            )
            a = int(self.policy.policy[(t,) + node])
            return Decision(u=self.controls[a].copy(), status="lookup", extras={**extras, "node": node})
        U = self.fine_controls
        m = next_mean(self.scenario, k, e, U)
        exit_cost = self.policy.model.exit_penalty * (ax_x.excess(m[:, 0]) + ax_y.excess(m[:, 1]))
        future = interpolate(self.W[t_next], self.axes, m[:, [2, 0, 1]])
        q = self.fine_control_cost + exit_cost + self.gamma * future
        if self.collision is not None:
            r_next = self.scenario.reference_at(k + 1)
            px, py = m[:, 0] + r_next[0], m[:, 1] + r_next[1]
            q += self.collision(px, py)
            if self.collision.n_movers:  # the scheduled movers at t_{k+1}, and at t_{k+1/2} against the midpoint
                q += self.collision.movers_at(k, px, py, 0.5 * (x[0] + px), 0.5 * (x[1] + py))
        i = int(np.argmin(q))
        return Decision(u=U[i].copy(), status="lookahead", extras={**extras, "q": float(q[i])})
