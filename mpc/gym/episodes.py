"""Episodes of an agent in the environment, and the safety filter's figures over paired episodes.

:func:`run_episode` drives one episode and keeps what a study reads (the trajectory, the run's metrics, the
filter's figures where a :class:`~mpc.gym.ShieldWrapper` is on).  :func:`filter_metrics` compares episodes with the
filter against the same agent's episodes without it, on the same seeds, as safe-control-gym reports its safety
filters: corrections per episode, the total and largest correction (in the cost's ``R`` norm), constraint
violations with and without the filter, and the tracking cost's change.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from .policy import tracking_env


@dataclass
class Episode:
    """One episode's record."""

    agent: str
    seed: int
    steps: int
    total_reward: float
    terminated: bool
    truncated: bool
    metrics: dict[str, Any]
    """The run's metrics, as ``summary.json`` (``closed_loop_cost``, ``collisions``, ...)."""
    states: np.ndarray
    controls: np.ndarray
    shield: dict[str, Any] | None = None
    """The filter's figures (``ShieldWrapper``'s ``info["shield"]``); None without a filter."""
    shield_ms: np.ndarray | None = None
    """``(steps,)`` the wrapper's own time each step; None without a filter."""

    @property
    def collided(self) -> bool:
        """Whether any step ended in a collision."""
        return int(self.metrics.get("collisions", 0)) > 0

    @property
    def cost(self) -> float:
        """The closed-loop cost (the sum of the stage costs: minus the rewards without the penalties)."""
        return float(self.metrics.get("closed_loop_cost", float("nan")))


def run_episode(env: Any, agent: Callable[[Any, Any], Any], seed: int, name: str | None = None) -> Episode:
    """Run ``agent`` (``agent(observation, info) -> action``) for one episode of ``env`` from ``reset(seed=seed)``.

    Parameters
    ----------
    env : gymnasium.Env
        A ``mpc_track/Tracking-v0`` environment, wrapped or not.
    agent : callable
        The policy.
    seed : int
        The episode's noise seed.
    name : str, optional
        The agent's label (default: its ``name`` attribute, else its type's name).

    Returns
    -------
    Episode
    """
    base = tracking_env(env)
    obs, info = env.reset(seed=int(seed))
    total, shield_ms = 0.0, []
    terminated = truncated = False
    while not (terminated or truncated):
        obs, reward, terminated, truncated, info = env.step(agent(obs, info))
        total += float(reward)
        if "shield_ms" in info:
            shield_ms.append(info["shield_ms"])
    p = base.plant
    return Episode(
        agent=name or str(getattr(agent, "name", type(agent).__name__)),
        seed=int(seed),
        steps=p.k,
        total_reward=total,
        terminated=bool(terminated),
        truncated=bool(truncated),
        metrics=base.metrics(),
        states=p.states[: p.k + 1].copy(),
        controls=p.controls[: p.k].copy(),
        shield=info.get("shield"),
        shield_ms=np.array(shield_ms) if shield_ms else None,
    )


def filter_metrics(plain: Sequence[Episode], filtered: Sequence[Episode]) -> dict[str, Any]:
    """The safety filter's figures over episodes paired by position (the same agent and seed, without the filter and
    with it).

    Parameters
    ----------
    plain, filtered : sequence of Episode
        The episodes without the filter and with it, pair by pair.

    Returns
    -------
    dict
        ``episodes``; ``runs_with_violation`` and ``violations`` (colliding steps) ``_without`` / ``_with`` the
        filter; ``corrections_per_episode`` (mean), ``correction_total`` (mean per episode) and ``correction_max``
        (over every episode), in ``R``'s norm; ``cost_change_mean`` and ``cost_change_median`` (the filtered
        episode's closed-loop cost over the plain one's, minus 1) and ``cost_change_clean_mean`` (the same on the
        pairs whose plain episode had no violation).

    Raises
    ------
    ValueError
        The two lists differ in length, or a pair's seeds differ.
    """
    if len(plain) != len(filtered):
        raise ValueError(f"filter_metrics: {len(plain)} plain episodes against {len(filtered)} filtered")
    for a, b in zip(plain, filtered, strict=True):
        if a.seed != b.seed:
            raise ValueError(f"filter_metrics: a pair of seeds {a.seed} and {b.seed}; pair the same seeds")
    figures = [e.shield or {} for e in filtered]
    change = np.array([b.cost / a.cost - 1.0 for a, b in zip(plain, filtered, strict=True)])
    clean = np.array([not a.collided for a in plain], dtype=bool)
    n = len(plain)

    def mean(values: Any) -> float:
        arr = np.asarray(values, dtype=float)
        return float(arr.mean()) if arr.size else float("nan")

    return {
        "episodes": n,
        "runs_with_violation_without": sum(e.collided for e in plain),
        "runs_with_violation_with": sum(e.collided for e in filtered),
        "violations_without": sum(int(e.metrics.get("collisions", 0)) for e in plain),
        "violations_with": sum(int(e.metrics.get("collisions", 0)) for e in filtered),
        "corrections_per_episode": mean([f.get("corrections", 0) for f in figures]),
        "correction_total": mean([f.get("correction_total", 0.0) for f in figures]),
        "correction_max": max((float(f.get("correction_max", 0.0)) for f in figures), default=float("nan")),
        "cost_change_mean": mean(change),
        "cost_change_median": float(np.median(change)) if n else float("nan"),
        "cost_change_clean_mean": mean(change[clean]),
    }
