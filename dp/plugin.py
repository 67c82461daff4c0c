"""What ``dp`` adds to the toolkit, registered when :mod:`mpc.plugins` loads it (the entry point in pyproject.toml).

* the controller ``gpi`` (:class:`dp.controller.GPIController`);
* the ``terminal`` provider ``gpi``: the scenario's GPI value as the MPCs' terminal cost
  (:class:`mpc.controllers.terminal.TerminalValue`);
* the ``guide`` provider ``gpi``: the GPI policy's own ``T``-step plan from the measured state
  (:class:`dp.rollout.PolicyRollout`), for an MPC to linearise around (:mod:`mpc.controllers.guide`);
* the ``shield`` provider ``dp``: the failure probability on the GPI grid (:class:`dp.safety.GridRisk`), which
  the safety shield of every controller filters by (:mod:`mpc.controllers.shield`);

each from the same policy ``--solver gpi`` uses (the same cache and fingerprint rules, one solve per
scenario and noise), or from the ``policy`` file given.

Importing this module is cheap: the classes are named by import path and built on first use.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from mpc.plugins import register_provider
from mpc.registry import SolverEntry, register
from mpc.scenario import Scenario


def terminal_value(scenario: Scenario, owner: str, policy: str | None = None, **gpi_options: Any):
    """The ``terminal=gpi`` value of ``scenario``: its GPI policy's ``V`` (``policy``: a policy file instead of
    the cache), as a :class:`~mpc.controllers.terminal.TerminalValue` for an MPC of the scenario's horizon."""
    from mpc.controllers.terminal import TerminalValue

    from .controller import GPIOptions

    if policy:
        gpi_options["policy"] = policy
    options = GPIOptions.build(f"{owner}: terminal=gpi", gpi_options)
    pol, from_cache = options.solved_policy(scenario, f"{owner}: terminal=gpi")
    out = TerminalValue.from_policy(pol, scenario, source=policy or "cache")
    out.info = {
        "from_cache": bool(from_cache),
        "gamma": pol.gamma,
        "horizon": pol.horizon.to_dict(),
        "table_mb": out.interpolant.nbytes / 2**20,
    }
    return out


class GPIGuide:
    """The ``guide=gpi`` guide: :meth:`plan` is the GPI look-ahead policy rolled out through the mean dynamics,
    :meth:`value` the policy's value (the cost-to-go the guided MPCs' check takes from where the reference stops)."""

    def __init__(self, rollout: Any):
        self.rollout = rollout

    def plan(self, k: int, x, T: int):
        from mpc.controllers.guide import GuidePlan

        X, U, _ = self.rollout.plan(k, x, T)
        return GuidePlan(X, U)

    def value(self, k: int, E) -> np.ndarray:
        """``V_k`` at errors ``E`` ``(n, 3)`` (:meth:`dp.rollout.PolicyRollout.value`)."""
        return self.rollout.value(k, E)


def guide(scenario: Scenario, owner: str, policy: str | None = None, **gpi_options: Any) -> GPIGuide:
    """The ``guide=gpi`` guide of ``scenario`` (``policy``: a policy file instead of the cache); a scenario GPI
    cannot serve is one :class:`~mpc.errors.OptionError` naming ``owner``'s option."""
    from mpc.errors import OptionError

    from .controller import GPIController
    from .rollout import PolicyRollout

    if policy:
        gpi_options["policy"] = policy
    try:
        gpi = GPIController(scenario, **gpi_options)
    except OptionError as exc:
        raise OptionError(f"{owner}: guide=gpi: {str(exc).removeprefix('gpi: ')}") from None
    made = GPIGuide(PolicyRollout(gpi))
    made.plan(0, np.asarray(scenario.start, dtype=float), 1)  # compiles (or loads) the kernels now, not in a step
    made.value(0, np.zeros((1, 3)))
    return made


register(
    SolverEntry(
        "gpi",
        "dp.controller:GPIController",
        "generalised policy iteration on a grid of the error state (stochastic, infinite horizon); sees the "
        "discs and the scheduled movers, not the pedestrians (a policy solved in advance cannot know them)",
        requires=("scipy",),
    )
)
#: the guided MPCs' settings, chosen on the tuning cases (suite instances 10-13 of the trap families, seeds
#: 1000-1002; docs/design.md, "Guides"): the RTI's QP solved to 3e-4 (its usual 1e-3 stops at the guide's plan,
#: which the warm start already meets) with no converged re-solve; three SQP iterations at 1e-4
GUIDED_PRESETS = (
    (
        "osqp-gpi",
        "mpc.controllers.qp:ConvexMPC",
        "convex CEC guided by GPI: one QP a step (RTI) around the GPI policy's T-step plan",
        ("osqp", "scipy"),
        (("guide", "gpi"), ("eps_abs", 3e-4), ("eps_rel", 3e-4), ("rti_step_limit", 0.0)),
    ),
    (
        "osqp-sqp-gpi",
        "mpc.controllers.qp:ConvexMPC",
        "convex CEC guided by GPI: three SQP iterations from the GPI policy's T-step plan",
        ("osqp", "scipy"),
        (("guide", "gpi"), ("sqp_iters", 3), ("eps_abs", 1e-4), ("eps_rel", 1e-4)),
    ),
    (
        "ipopt-gpi",
        "mpc.controllers.nlp:NonlinearMPC",
        "exact CEC guided by GPI: IPOPT from the GPI policy's T-step plan (no candidate plans)",
        ("casadi",),
        (("guide", "gpi"), ("candidates", False)),
    ),
)
for name, target, description, needs, defaults in GUIDED_PRESETS:
    register(SolverEntry(name, target, description, requires=needs, defaults=defaults))
register_provider("terminal", "gpi", terminal_value)
register_provider("guide", "gpi", guide)


def shield(scenario: Scenario, owner: str, policy: str | None = None, **options: Any):
    """The ``shield=dp`` risk model of ``scenario`` (:func:`dp.safety.risk_model`: ``horizon``, the policy file
    ``policy`` or the cache); a scenario no policy can be built for is one :class:`~mpc.errors.OptionError`."""
    from .safety import risk_model

    return risk_model(scenario, owner, policy=policy, **options)


register_provider("shield", "dp", shield)
