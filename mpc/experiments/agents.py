"""The moving agents' figures over many runs, and the agent-free runs their cost is measured against.

Per run, :meth:`mpc.agents.track.AgentTrack.metrics` gives the agent metrics (``summary.json``).  Over the runs of
one controller on one scenario (a comparison's seeds, a suite family's instances and seeds) :func:`agent_aggregate`
counts, as the field does (T-MPC++'s protocol):

- ``runs_with_agent_collision``: runs in which the robot touched an agent at least once (a step with a negative
  gap on the continuous motion), and ``runs_with_moving_contact``: runs with a contact that began while the robot
  moved (commanded ``v > 0.05`` m/s on that step: a walker running into a robot at rest is the walker's);
- ``agent_contacts_per_run`` and ``agent_contacts_moving_per_run``: contact episodes per run (mean);
- ``runs_with_mover_collision``: runs touching a scheduled mover;
- ``min_agent_distance``: the least gap of any run (metres; negative inside an agent);
- with the agent-free runs, ``cost_vs_agent_free``: the closed-loop cost summed over the runs over the same sum
  of the runs of the same controller, seeds and scenario with every agent taken out (:func:`agent_free`), and
  ``cost_vs_agent_free_median``, the median of the per-run ratios.

The agent-free run of a scenario is :func:`agent_free` of it, run side by side with the same seeds (its noise is
the same sequence: it depends on the seed only).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from ..scenario import Scenario

#: the label suffix of a variant's agent-free twin in an experiment's runs
AGENT_FREE = "@agent-free"


def agent_free(scenario: Scenario) -> Scenario:
    """``scenario`` with its scheduled movers and pedestrians taken out (the rest unchanged)."""
    return scenario.replace(agents=(), crowd=None)


def wants_agent_free(scenario: Scenario, agent_free_runs: bool | None) -> bool:
    """Whether to run the agent-free twins: asked for, or (``None``) where the scenario has agents."""
    if agent_free_runs is None:
        return scenario.has_agents
    return bool(agent_free_runs) and scenario.has_agents


def agent_aggregate(summaries: Sequence[dict[str, Any]], free_costs: Sequence[float] | None = None) -> dict[str, Any]:
    """The agent figures of the module docstring over runs' ``summary.json`` objects.

    Parameters
    ----------
    summaries : sequence of dict
        The runs' summaries (each with the agent metrics).
    free_costs : sequence of float, optional
        The closed-loop cost of each run's agent-free twin, in the same order.

    Returns
    -------
    dict
        The figures (empty where the runs have no agent metrics).
    """
    ok = [s for s in summaries if "agent_collisions" in s]
    if not ok:
        return {}
    out: dict[str, Any] = {
        "runs_with_agent_collision": int(sum(s["agent_collisions"] > 0 for s in ok)),
        "runs_with_moving_contact": int(sum(s["agent_contacts_moving"] > 0 for s in ok)),
        "agent_contacts_per_run": float(np.mean([s["agent_contacts"] for s in ok])),
        "agent_contacts_moving_per_run": float(np.mean([s["agent_contacts_moving"] for s in ok])),
        "runs_with_mover_collision": int(sum(s["agent_collisions_movers"] > 0 for s in ok)),
        "runs_with_pedestrian_collision": int(sum(s["agent_collisions_pedestrians"] > 0 for s in ok)),
        "min_agent_distance": float(min(s["min_agent_distance"] for s in ok)),
    }
    if free_costs is not None and len(free_costs) == len(ok):
        cost = np.array([s["closed_loop_cost"] for s in ok], dtype=float)
        free = np.asarray(free_costs, dtype=float)
        out["agent_free_cost"] = float(free.mean())
        out["cost_vs_agent_free"] = float(cost.sum() / free.sum()) if free.sum() > 0 else float("nan")
        out["cost_vs_agent_free_median"] = float(np.median(cost / np.where(free > 0, free, np.nan)))
    return out
