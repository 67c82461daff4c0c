"""The Gymnasium study behind the results part ``gym``: agents driven through the environment on the trap families,
with and without the safety shield as a wrapper (``mpc.gym.ShieldWrapper``).

Agents: a uniformly random agent (``mpc.gym.RandomAgent``, seeded by the episode's seed, so the paired episodes
propose the same actions) and the obstacle-blind proportional controller ``baseline`` (``mpc.gym.policy``).  Every
agent runs every case and seed twice, without the wrapper and with it (the same noise), every run its full length
(``terminate_on_collision=False``, so runs compare with the suite's).  Per agent and setting: runs with a collision,
colliding steps, stalled runs (the suite's rule), and the filter's figures safe-control-gym reports
(``mpc.gym.filter_metrics``: corrections per episode, total and largest correction in ``R``'s norm, violations with
and without it, the tracking cost's change).  The wrapper's overhead per step is timed in one process beside the
filter's own time (``Shield.decide``) and the environment's step.

Case sets (docs/design.md, "How to read the figures"): ``report`` (instances 0-4, instance ``i`` with the suite's
seeds ``10 i .. 10 i + 9``: 250 runs an agent), ``held-out`` (instances 5-7, seeds 100-101), ``tuning`` (instances
10-13, seeds 1000-1002); ``python -m lab.benchmarks.gym`` runs any of them.
"""

from __future__ import annotations

import time
from collections.abc import Mapping, Sequence
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np

from mpc.controllers.shield import DEFAULT_EPS, DEFAULT_SLACK

TRAPS = ("on-path", "field", "gate", "crossing", "waypoints")
AGENTS = ("random", "baseline")
#: name -> (instances, seeds per instance: a tuple, or None for the suite's 10 i .. 10 i + 9)
CASES: dict[str, tuple[tuple[int, ...], tuple[int, ...] | None]] = {
    "report": ((0, 1, 2, 3, 4), None),
    "held-out": ((5, 6, 7), (100, 101)),
    "tuning": ((10, 11, 12, 13), (1000, 1001, 1002)),
}
REPORT_SEEDS = 10
#: the quick version: one waypoint instance (its failure probability is one backward sweep), one seed, short runs
QUICK: dict[str, Any] = {"families": ("waypoints",), "instances": (0,), "seeds": (0,), "steps": 40}
UNSHIELDED = "none"
#: the wrapper settings the part runs: its defaults, and the controllers' shield defaults (``--shield dp``) beside them
SETTINGS: tuple[dict[str, float], ...] = ({}, {"eps": DEFAULT_EPS, "slack": DEFAULT_SLACK})
#: the overhead's timing runs: the first instance of each family, these seeds, one process
OVERHEAD_SEEDS = (0, 1)
#: the figure's runs (full version): one case and seed, each agent without and with the wrapper
FIGURE_CASE: tuple[str, int, int] = ("gate", 0, 0)


def case_seeds(instance: int, seeds: tuple[int, ...] | None) -> tuple[int, ...]:
    """The seeds of ``instance``: the given ones, or the suite's (``10 i .. 10 i + 9``)."""
    if seeds is not None:
        return tuple(seeds)
    return tuple(range(instance * REPORT_SEEDS, (instance + 1) * REPORT_SEEDS))


def setting_label(setting: Mapping[str, Any]) -> str:
    """``ShieldWrapper(eps=0.001)``: a wrapper setting's label (the defaults: ``ShieldWrapper()``)."""
    return "ShieldWrapper(" + ", ".join(f"{k}={v}" for k, v in sorted(setting.items())) + ")"


def make_agent(name: str, env: Any, seed: int) -> Any:
    """The agent ``name`` (``random`` or a registered controller) for one episode of ``env``."""
    import mpc.gym

    return mpc.gym.RandomAgent(env, seed) if name == "random" else mpc.gym.policy(name, env)


def _case(job: tuple[str, int, tuple[int, ...], tuple[str, ...], tuple[dict, ...], int | None]) -> list[dict]:
    """Every agent, seed and setting on one case: records with the episode's figures."""
    import mpc.gym
    from mpc.metrics import position_errors
    from mpc.suite.report import STALL_ERROR, STALL_FRACTION

    family, instance, seeds, agents, settings, steps = job
    env = mpc.gym.TrackingEnv(family=family, instance=instance, steps=steps, terminate_on_collision=False)
    refs = env.scenario.reference_at(np.arange(env.plant.steps + 1))
    wrapped = [(setting_label(s), mpc.gym.ShieldWrapper(env, **s)) for s in settings]
    out = []
    for agent in agents:
        for seed in seeds:
            for label, e in [(UNSHIELDED, env), *wrapped]:
                ep = mpc.gym.run_episode(e, make_agent(agent, e, seed), seed, name=agent)
                stall = float(np.mean(position_errors(ep.states, refs[: len(ep.states)])[1:] > STALL_ERROR))
                out.append(
                    {
                        "family": family,
                        "instance": instance,
                        "seed": seed,
                        "agent": agent,
                        "setting": label,
                        "stalled": stall > STALL_FRACTION,
                        "episode": ep,
                    }
                )
    return out


def run_cases(
    families: Sequence[str],
    instances: Sequence[int],
    seeds: tuple[int, ...] | None,
    settings: Sequence[Mapping[str, Any]],
    agents: Sequence[str] = AGENTS,
    steps: int | None = None,
    workers: int = 1,
) -> list[dict]:
    """Every agent on every case and seed, unshielded and under each wrapper setting (``{}``: the defaults)."""
    jobs = [
        (f, int(i), case_seeds(int(i), seeds), tuple(agents), tuple(dict(s) for s in settings), steps)
        for f in families
        for i in instances
    ]
    if workers > 1:
        with ProcessPoolExecutor(max_workers=workers) as pool:
            parts = list(pool.map(_case, jobs))
    else:
        parts = [_case(j) for j in jobs]
    return [r for p in parts for r in p]


def summarize(records: Sequence[dict]) -> list[dict]:
    """Per agent and setting: runs, runs with a collision, colliding steps, stalled runs; for a wrapper setting,
    ``mpc.gym.filter_metrics`` against the same agent's unshielded runs (paired by case and seed)."""
    from mpc.gym import filter_metrics

    def key(r: Mapping[str, Any]) -> tuple:
        return (r["family"], r["instance"], r["seed"], r["agent"])

    plain = {key(r): r for r in records if r["setting"] == UNSHIELDED}
    out = []
    for agent, setting in dict.fromkeys((r["agent"], r["setting"]) for r in records):
        rows = [r for r in records if r["agent"] == agent and r["setting"] == setting]
        eps = [r["episode"] for r in rows]
        row: dict[str, Any] = {
            "agent": agent,
            "setting": setting,
            "runs": len(rows),
            "runs_with_collision": sum(e.collided for e in eps),
            "collisions": sum(int(e.metrics["collisions"]) for e in eps),
            "stalled": sum(bool(r["stalled"]) for r in rows),
            "cost_mean": float(np.mean([e.cost for e in eps])),
        }
        if setting != UNSHIELDED:
            row["filter"] = filter_metrics([plain[key(r)]["episode"] for r in rows], eps)
            row["colliding_cases"] = sorted(
                {f"{r['family']}/{r['instance']}/{r['seed']}" for r in rows if r["episode"].collided}
            )
        out.append(row)
    return out


def overhead(families: Sequence[str], seeds: Sequence[int], steps: int | None = None) -> dict[str, Any]:
    """The wrapper's time per step, in this process, side by side: every step of each agent's episodes on the first
    instance of each family (unshielded, then wrapped, then wrapped with the filter timed alone).

    Returns
    -------
    dict
        Per quantity (``env_step``: the environment's step unwrapped; ``wrapped_step``: the wrapper's step;
        ``overhead``: the wrapper's own time, ``info["shield_ms"]``; ``filter``: ``Shield.decide`` alone), the
        ``median``, ``p90``, ``p99`` and ``max`` in ms, and ``steps``.
    """
    import mpc.gym

    times: dict[str, list[float]] = {"env_step": [], "wrapped_step": [], "overhead": [], "filter": []}
    for family in families:
        env = mpc.gym.TrackingEnv(family=family, instance=0, steps=steps, terminate_on_collision=False)
        wrapped = mpc.gym.ShieldWrapper(env)
        timed = mpc.gym.ShieldWrapper(env, model=wrapped.shield.model)
        decide = timed.shield.decide

        def timed_decide(k: int, x: np.ndarray, u: np.ndarray, forecast: Any = None, decide: Any = decide) -> Any:
            t0 = time.perf_counter()
            choice = decide(k, x, u, forecast)
            times["filter"].append(1e3 * (time.perf_counter() - t0))
            return choice

        timed.shield.decide = timed_decide  # type: ignore[method-assign,assignment]
        for agent in AGENTS:
            for seed in seeds:
                for kind, e in (("env_step", env), ("wrapped_step", wrapped), (None, timed)):
                    a = make_agent(agent, e, seed)
                    obs, info = e.reset(seed=seed)
                    done = False
                    while not done:
                        action = a(obs, info)
                        t0 = time.perf_counter()
                        obs, _, term, trunc, info = e.step(action)
                        dt = 1e3 * (time.perf_counter() - t0)
                        done = term or trunc
                        if kind is not None:
                            times[kind].append(dt)
                        if kind == "wrapped_step":
                            times["overhead"].append(info["shield_ms"])
    out: dict[str, Any] = {}
    for name, values in times.items():
        v = np.array(values)
        out[name] = {
            "median": float(np.median(v)),
            "p90": float(np.percentile(v, 90)),
            "p99": float(np.percentile(v, 99)),
            "max": float(v.max()),
            "steps": int(v.size),
        }
    return out


def figure_runs(family: str, instance: int, seed: int, steps: int | None = None) -> dict[str, Any]:
    """The figure's episodes: each agent on one case and seed without and with the wrapper (states as lists)."""
    import mpc.gym

    env = mpc.gym.TrackingEnv(family=family, instance=instance, steps=steps, terminate_on_collision=False)
    wrapped = mpc.gym.ShieldWrapper(env)
    runs = {}
    for agent in AGENTS:
        for label, e in ((UNSHIELDED, env), ("shielded", wrapped)):
            ep = mpc.gym.run_episode(e, make_agent(agent, e, seed), seed, name=agent)
            runs[f"{agent}|{label}"] = {"states": ep.states.tolist(), "collisions": int(ep.metrics["collisions"])}
    return {"family": family, "instance": instance, "seed": seed, "runs": runs}


def _pct(x: float) -> str:
    return f"{100 * x:+.1f} %" if np.isfinite(x) else "n/a"


def summary_rows(summary: Sequence[Mapping[str, Any]]) -> list[list[Any]]:
    rows = []
    for r in summary:
        f = r.get("filter")
        rows.append(
            [
                r["agent"] if r["setting"] == UNSHIELDED else f"{r['agent']} + {r['setting']}",
                r["runs"],
                r["runs_with_collision"],
                r["collisions"],
                r["stalled"],
                f"{f['corrections_per_episode']:.1f}" if f else "",
                f"{f['correction_total']:.2f} / {f['correction_max']:.2f}" if f else "",
                f"{_pct(f['cost_change_mean'])} / {_pct(f['cost_change_median'])}" if f else "",
            ]
        )
    return rows


SUMMARY_HEAD = [
    "agent",
    "runs",
    "runs with a collision",
    "colliding steps",
    "stalled",
    "corrections / episode",
    "correction total (mean) / largest, R norm",
    "cost vs unwrapped, mean / median",
]


def summary_reading(summary: Sequence[Mapping[str, Any]]) -> str:
    plain = {r["agent"]: r for r in summary if r["setting"] == UNSHIELDED}
    parts = []
    for r in summary:
        if r["setting"] == UNSHIELDED:
            continue
        p = plain.get(r["agent"])
        share = 100.0 * r["runs_with_collision"] / max(r["runs"], 1)
        before = f"{p['runs_with_collision']} of {p['runs']} -> " if p else ""
        parts.append(
            f"{r['agent']} + {r['setting']}: runs with a collision {before}{r['runs_with_collision']} of {r['runs']} "
            f"({share:.1f} %), {r['filter']['corrections_per_episode']:.1f} corrections an episode, cost "
            f"{_pct(r['filter']['cost_change_median'])} (median over the pairs)"
        )
    return "; ".join(parts) + "."


def write_figure(fig_data: Mapping[str, Any], path: Path) -> Path:
    """The figure's episodes over the case's scene: one panel per agent, unwrapped and wrapped, collisions marked."""
    from mpc.plots import draw_scene, new_figure
    from mpc.suite.families import generate

    sc = generate(fig_data["family"], int(fig_data["instance"]))
    fig = new_figure(figsize=(4.2 * len(AGENTS), 4.4))
    axes = fig.subplots(1, len(AGENTS))
    for ax, agent in zip(np.atleast_1d(axes), AGENTS, strict=True):
        draw_scene(ax, sc, int(getattr(sc.reference, "period_steps", 0) or sc.steps))
        for label, color in ((UNSHIELDED, "tab:red"), ("shielded", "tab:blue")):
            run = fig_data["runs"][f"{agent}|{label}"]
            X = np.asarray(run["states"])
            name = "unwrapped" if label == UNSHIELDED else "ShieldWrapper"
            ax.plot(X[:, 0], X[:, 1], color=color, lw=1.1, label=f"{name}: {run['collisions']} colliding steps")
            hits = sc.clearance(X[1:, :2]) < 0
            if hits.any():
                ax.plot(X[1:][hits, 0], X[1:][hits, 1], "o", mfc="none", mec=color, ms=5)
        ax.set_title(f"{agent}, {sc.name}, seed {fig_data['seed']}", fontsize=9)
        ax.legend(loc="upper right", fontsize=7)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=100)
    return path
