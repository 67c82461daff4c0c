"""Measuring the safety shield (``shield=dp``): paired runs with and without it, its step overhead, the solve of its
failure probability against the policy's, and its calibration against Monte Carlo.

A *pair* is one controller run on one case and seed twice, unshielded and shielded (the same noise): the
shield's effect is read run by run.  Per controller and shield setting, over a set of pairs:

- runs with a collision, stalled runs (the suite's rule: position error over 1 m on more than 10 % of the
  steps), solver failures;
- the cost increase over the unshielded run on the runs where the unshielded run did not collide (mean and
  largest), and on the runs the shield never intervened in (which must be 0: the same run);
- interventions per run.

Used by the results page's ``shield`` part (:mod:`dp.results`) and by ``benchmarks/benchmark_shield.py`` (the
tuning and held-out cases that chose the defaults).
"""

from __future__ import annotations

import hashlib
import json
import subprocess
import sys
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from mpc.experiments import RunSettings, Variant, execute
from mpc.scenario import Scenario
from mpc.simulate import RunResult
from mpc.suite.report import STALL_FRACTION, stall_fraction

#: the label of the unshielded member of a pair
UNSHIELDED = "none"


@dataclass(frozen=True)
class Case:
    """One scenario and the seeds it runs."""

    name: str
    scenario: Scenario
    seeds: tuple[int, ...]


def shield_label(solver: str, options: Mapping[str, Any]) -> str:
    """``osqp[shield=dp,shield_eps=0.05]``: a shielded variant's label (its options sorted)."""
    items = {"shield": "dp", **options}
    return f"{solver}[{','.join(f'{k}={v}' for k, v in sorted(items.items(), key=lambda kv: kv[0] != 'shield'))}]"


def record(run: RunResult) -> dict[str, Any]:
    """The figures of one run a pair compares."""
    m = run.metrics
    s = run.extras_summary
    return {
        "cost": float(m["closed_loop_cost"]),
        "collisions": int(m["collisions"]),
        "stall_fraction": stall_fraction(run),
        "failures": int((~run.ok).sum()),
        "interventions": int(s.get("shield_interventions", 0)),
        "step_median_ms": float(np.median(run.step_ms)),
        "states_digest": hashlib.sha1(run.states.tobytes()).hexdigest(),
    }


def paired_runs(
    cases: Sequence[Case],
    solvers: Sequence[str],
    shields: Sequence[Mapping[str, Any]],
    workers: int = 1,
    steps: int | None = None,
) -> list[dict[str, Any]]:
    """Every solver on every case and seed, unshielded and with each shield setting.

    Parameters
    ----------
    cases : sequence of Case
        The scenarios and their seeds.
    solvers : sequence of str
        Registered solver names (or variants without a shield).
    shields : sequence of mapping
        Shield settings (``{}`` is the defaults; ``shield=dp`` is added).
    workers : int
        Local worker processes (step times are then timing-sensitive).
    steps : int, optional
        Every run's length (default each scenario's).

    Returns
    -------
    list of dict
        One record per (case, seed, solver, setting): ``case``, ``seed``, ``solver``, ``setting`` (the
        shielded label, or ``none``) and :func:`record`'s figures.
    """
    from mpc.experiments import solver_spec, variant_options

    out: list[dict[str, Any]] = []
    groups: dict[tuple[int, ...], list[Case]] = {}
    for c in cases:
        groups.setdefault(c.seeds, []).append(c)
    for seeds, group in groups.items():
        variants, meta = [], {}
        for c in group:
            sc = c.scenario.replace(steps=steps) if steps else c.scenario
            for s in solvers:
                spec = solver_spec(s)
                for setting in [None, *shields]:
                    label = UNSHIELDED if setting is None else shield_label(s, setting)
                    opts = variant_options(spec, None if setting is None else {"shield": "dp", **setting})
                    key = f"{c.name}|{s}|{label}"
                    variants.append(Variant(key, spec.solver, sc, opts))
                    meta[key] = (c.name, s, label)
        runs = execute(variants, list(seeds), RunSettings(), workers=workers)
        for key, results in runs.items():
            name, s, label = meta[key]
            for seed, run in zip(seeds, results, strict=True):
                out.append({"case": name, "seed": int(seed), "solver": s, "setting": label, **record(run)})
    return out


def summarize(records: Sequence[Mapping[str, Any]]) -> list[dict[str, Any]]:
    """Per (solver, setting): the module docstring's figures over the pairs (the unshielded rows as they are).

    Returns
    -------
    list of dict
        ``solver``, ``setting``, ``runs``, ``runs_with_collision``, ``stalled``, ``failures``,
        ``interventions_per_run``, ``cost_increase_mean`` and ``_max`` (shielded over unshielded, on runs
        whose unshielded member did not collide), ``untouched`` (runs without an intervention) and
        ``untouched_cost_change`` (their largest change, 0 when unchanged), ``step_overhead_ms`` (median over
        pairs of the shielded run's median step minus the unshielded one's).
    """
    base = {(r["case"], r["seed"], r["solver"]): r for r in records if r["setting"] == UNSHIELDED}
    keys = list(dict.fromkeys((r["solver"], r["setting"]) for r in records))
    out = []
    for solver, setting in keys:
        rows = [r for r in records if r["solver"] == solver and r["setting"] == setting]
        pairs = [(base[r["case"], r["seed"], solver], r) for r in rows]
        clean = [(b, r) for b, r in pairs if b["collisions"] == 0]
        inc = np.array([r["cost"] / b["cost"] - 1.0 for b, r in clean]) if clean else np.zeros(0)
        untouched = [(b, r) for b, r in pairs if r["interventions"] == 0]
        out.append(
            {
                "solver": solver,
                "setting": setting,
                "runs": len(rows),
                "runs_with_collision": sum(r["collisions"] > 0 for r in rows),
                "stalled": sum(r["stall_fraction"] > STALL_FRACTION for r in rows),
                "failures": sum(r["failures"] for r in rows),
                "interventions_per_run": float(np.mean([r["interventions"] for r in rows])),
                "cost_increase_mean": float(inc.mean()) if inc.size else float("nan"),
                "cost_increase_max": float(inc.max()) if inc.size else float("nan"),
                "untouched": len(untouched),
                "untouched_cost_change": max((abs(r["cost"] - b["cost"]) for b, r in untouched), default=0.0),
                "untouched_same_run": all(r["states_digest"] == b["states_digest"] for b, r in untouched),
                "step_overhead_ms": float(np.median([r["step_median_ms"] - b["step_median_ms"] for b, r in pairs])),
            }
        )
    return out


def decide_overhead(scenario: Scenario, seeds: Sequence[int], solver: str = "osqp", **shield: Any) -> dict[str, float]:
    """The shield's own time per step, in this process: each step of shielded runs of ``solver``, the filter
    (:meth:`mpc.shield.Shield.decide`) timed on its own at the run's states and proposals.

    Returns
    -------
    dict
        ``median_us``, ``p90_us``, ``max_us`` of the filter per step, ``steps``, and ``intervened_median_us`` (the
        steps it replaced the control at).
    """
    from mpc import make_controller, simulate

    c = make_controller(solver, scenario, shield="dp", **shield)
    times, hit = [], []
    for seed in seeds:
        run = simulate(scenario, c, seed=int(seed))
        proposals = run.controls.copy()
        for k in range(run.steps):
            t0 = time.perf_counter()
            choice = c.shield.decide(k, run.states[k], proposals[k])
            times.append(time.perf_counter() - t0)
            hit.append(choice.shielded)
    us = 1e6 * np.array(times)
    hit_arr = np.array(hit, dtype=bool)
    return {
        "median_us": float(np.median(us)),
        "p90_us": float(np.percentile(us, 90)),
        "max_us": float(us.max()),
        "steps": int(us.size),
        "intervened_median_us": float(np.median(us[hit_arr])) if hit_arr.any() else float("nan"),
    }


def solve_costs_alone(scenario_toml: str | None, horizon: int, timeout: float = 900.0) -> dict[str, Any] | None:
    """The policy's solve and F's, each in a fresh process (time and peak memory), and the H-step recursion's
    time for comparison: ``{"policy": {...}, "risk": {...}, "finite": {...}}`` or None where a process failed.

    Parameters
    ----------
    scenario_toml : str or None
        A scenario file (None: the default scenario).
    horizon : int
        The shield's look-ahead.
    timeout : float
        Seconds per process.
    """
    load = f"load_scenario({scenario_toml!r})" if scenario_toml else "Scenario.default()"
    head = (
        "import json, resource, time\n"
        "from mpc.scenario import Scenario, load_scenario\n"
        "from dp.grid import preset\n"
        "from dp.policy import solve_policy\n"
        f"sc = {load}\n"
    )
    peak = "resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024"
    codes = {
        "policy": head + "t = time.perf_counter(); pol, res = solve_policy(sc, preset('default'))\n"
        "print(json.dumps({'build_s': pol.info['build_s'], 'solve_s': res.time_s, "
        f"'total_s': time.perf_counter() - t, 'peak_mb': {peak}}}))\n",
        "risk": head + "from dp.safety import solve_risk\n"
        "pol, _ = solve_policy(sc, preset('default'))\n"
        f"before = {peak}\n"
        f"t = time.perf_counter(); table, _ = solve_risk(sc, pol, {int(horizon)})\n"
        "print(json.dumps({'build_s': table.info['build_s'], 'solve_s': table.info['solve_s'], "
        f"'total_s': time.perf_counter() - t, 'peak_mb': {peak}, 'peak_before_mb': before, "
        "'sweeps': table.info['sweeps'], 'table_mb': table.info['table_mb']}))\n",
        "finite": head + "from dp.safety import RiskMDP, finite_risk, risk_mdp\n"
        "mdp = risk_mdp(sc, preset('default')).prepare()\n"
        f"t = time.perf_counter(); finite_risk(RiskMDP(mdp, 1.0), {int(horizon)})\n"
        f"print(json.dumps({{'solve_s': time.perf_counter() - t, 'peak_mb': {peak}}}))\n",
    }
    out: dict[str, Any] = {}
    for name, code in codes.items():
        try:
            proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=timeout)
            out[name] = json.loads(proc.stdout.strip().splitlines()[-1]) if proc.returncode == 0 else None
        except (OSError, subprocess.SubprocessError, ValueError, IndexError):
            out[name] = None
    return out


def calibration_states(risk: Any, step: int, lo: float = 1e-3, hi: float = 0.5, count: int = 8) -> list[np.ndarray]:
    """States at ``step`` whose ``F*`` spreads over ``[lo, hi]`` (chosen by ``F*`` alone, before any Monte Carlo):
    positions on rays from each disc's centre through the reference's point and 40 degrees either side, at
    clearances 0.02-0.5 m, facing the centre and on the reference's heading; then ``count`` of them nearest to
    log-uniform levels of ``F*``.

    Returns
    -------
    list of ndarray
        ``(3,)`` states.
    """
    sc = risk.scenario
    r = sc.reference_at(step)
    cand: list[np.ndarray] = []
    for o in sc.obstacles:
        c = np.asarray(o.center, dtype=float)
        base = float(np.arctan2(r[1] - c[1], r[0] - c[0]))
        for ang in (base, base + 0.7, base - 0.7):
            for d in np.linspace(0.02, 0.5, 25):
                p = c + (o.radius + d) * np.array([np.cos(ang), np.sin(ang)])
                if sc.clearance(p) > 0:
                    cand += [np.array([p[0], p[1], ang + np.pi]), np.array([p[0], p[1], r[2]])]
    if not cand:
        return []
    F = np.array([risk.least(step, x)[0] for x in cand])
    ok = np.flatnonzero((lo <= F) & (hi >= F))
    picked: list[int] = []
    for level in np.geomspace(lo, hi, count):
        if not len(ok):
            break
        j = int(ok[np.argmin(np.abs(np.log(F[ok]) - np.log(level)))])
        if j not in picked:
            picked.append(j)
    return [cand[j] for j in picked]


def calibration(risk: Any, step: int, states: Sequence[np.ndarray], runs: int, seed: int = 0) -> list[dict[str, float]]:
    """``F*`` against the Monte Carlo frequency of :func:`dp.safety.failure_runs` from each state.

    Returns
    -------
    list of dict
        ``F``, ``observed``, ``lo``, ``hi`` (the 3-sigma Wilson interval), ``runs``, ``x``, ``y``, ``theta``.
    """
    from .safety import failure_runs, wilson

    rng = np.random.default_rng(seed)
    out = []
    for x in states:
        F, _ = risk.least(step, x)
        hits, n = failure_runs(risk, step, x, runs, rng)
        lo, hi = wilson(hits, n)
        out.append({"F": F, "observed": hits / n, "lo": lo, "hi": hi, "runs": n, "x": x[0], "y": x[1], "theta": x[2]})
    return out
