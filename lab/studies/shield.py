"""Measuring the safety shield (``shield=dp``): paired runs with and without it, its step overhead, the solve of its
failure probability against the policy's, and its calibration against Monte Carlo.

A *pair* is one controller run on one case and seed twice, unshielded and shielded (the same noise): the
shield's effect is read run by run.  Per controller and shield setting, over a set of pairs:

- runs with a collision, stalled runs (the suite's rule: position error over 1 m on more than 10 % of the
  steps), solver failures;
- the cost increase over the unshielded run on the runs where the unshielded run did not collide (mean and
  largest), and on the runs the shield never intervened in (which must be 0: the same run);
- interventions per run.

Used by the results page's ``shield`` part (:mod:`lab.parts.shield`) and by ``python -m lab.benchmarks.shield``
(the tuning and held-out cases that chose the defaults).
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
    """The shield's own time per step, in this process: the filter
    (:meth:`mpc.controllers.shield.Shield.decide`) timed at every step of shielded runs of ``solver``, on the
    controller's own proposals.

    Returns
    -------
    dict
        ``median_us``, ``p90_us``, ``max_us`` of the filter per step, ``steps``, and ``intervened_median_us`` (the
        steps it replaced the control at; NaN where it never did).
    """
    from mpc import make_controller, simulate

    c = make_controller(solver, scenario, shield="dp", **shield)
    filt = c.shield
    decide = filt.decide
    times: list[float] = []
    hit: list[bool] = []

    def timed(k: int, x: np.ndarray, u: np.ndarray, forecast: Any = None) -> Any:
        t0 = time.perf_counter()
        choice = decide(k, x, u, forecast)
        times.append(time.perf_counter() - t0)
        hit.append(choice.shielded)
        return choice

    filt.decide = timed
    for seed in seeds:
        simulate(scenario, c, seed=int(seed))
    us = 1e6 * np.array(times)
    hit_arr = np.array(hit, dtype=bool)
    return {
        "median_us": float(np.median(us)),
        "p90_us": float(np.percentile(us, 90)),
        "max_us": float(us.max()),
        "steps": int(us.size),
        "interventions": int(hit_arr.sum()),
        "intervened_median_us": float(np.median(us[hit_arr])) if hit_arr.any() else float("nan"),
    }


def solve_costs_alone(scenario_toml: str | None, horizon: int, timeout: float = 900.0) -> dict[str, Any]:
    """The policy's solve and F's, each in a fresh process (time and peak memory; F's process loads the policy from
    the cache, ``policy_cached``, else its peak is the policy's solve), and the H-step recursion's time for
    comparison: ``{"policy": {...}, "risk": {...}, "finite": {...}}``, an entry None where its process failed.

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
        "risk": head + "from dp.policy import cached_solve\n"
        "from dp.safety import solve_risk\n"
        "pol, cached = cached_solve(sc, preset('default'))\n"
        f"before = {peak}\n"
        f"t = time.perf_counter(); table, _ = solve_risk(sc, pol, {int(horizon)})\n"
        "print(json.dumps({'build_s': table.info['build_s'], 'solve_s': table.info['solve_s'], "
        f"'total_s': time.perf_counter() - t, 'peak_mb': {peak}, 'peak_before_mb': before, 'policy_cached': cached, "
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


def solve_costs_side_by_side(scenario: Scenario, grid: str, horizon: int) -> dict[str, Any]:
    """The policy's solve and F's on the preset ``grid``, one after the other in this process (time; the peak
    memory is this process's so far, for both): the quick run's stand-in for :func:`solve_costs_alone`."""
    from dp.grid import preset
    from dp.policy import peak_memory_mb, solve_policy
    from dp.safety import solve_risk

    t0 = time.perf_counter()
    pol, _ = solve_policy(scenario, preset(grid))
    t1 = time.perf_counter()
    solve_risk(scenario, pol, horizon)
    t2 = time.perf_counter()
    peak = peak_memory_mb()
    return {"policy": {"total_s": t1 - t0, "peak_mb": peak}, "risk": {"total_s": t2 - t1, "peak_mb": peak}}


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
    """``F*`` against the Monte Carlo frequency of :func:`lab.studies.montecarlo.failure_runs` from each state.

    Returns
    -------
    list of dict
        ``F``, ``observed``, ``lo``, ``hi`` (the 3-sigma Wilson interval), ``runs``, ``x``, ``y``, ``theta``.
    """
    from .montecarlo import failure_runs, wilson

    rng = np.random.default_rng(seed)
    out = []
    for x in states:
        F, _ = risk.least(step, x)
        hits, n = failure_runs(risk, step, x, runs, rng)
        lo, hi = wilson(hits, n)
        out.append({"F": F, "observed": hits / n, "lo": lo, "hi": hi, "runs": n, "x": x[0], "y": x[1], "theta": x[2]})
    return out


def suite_records(result: Any) -> list[dict[str, Any]]:
    """A suite's runs as :func:`summarize`'s records: ``X[shield=dp...]`` is the shielded member of ``X``'s pair."""
    from mpc.experiments import solver_spec

    out = []
    for run in result.runs:
        if not run.applicable:
            continue
        spec = solver_spec(run.solver)
        shielded = dict(spec.options).get("shield", "none") != "none"
        base = spec.solver if shielded else run.solver
        setting = run.solver if shielded else UNSHIELDED
        out.append(
            {
                "case": f"{run.family}/{run.instance}",
                "seed": run.seed,
                "solver": base,
                "setting": setting,
                **record(run.outcome),
            }
        )
    return out


def calibration_figure(rows: Sequence[Mapping[str, Any]], path: Any) -> None:
    """Predicted ``F*`` against the observed frequency (3-sigma Wilson intervals), the diagonal drawn."""
    from mpc.plots import new_figure

    fig = new_figure(figsize=(5.2, 5.0))
    ax = fig.subplots()
    F = np.array([r["F"] for r in rows])
    obs = np.array([r["observed"] for r in rows])
    lo, hi = np.array([r["lo"] for r in rows]), np.array([r["hi"] for r in rows])
    floor = 1e-4
    ax.errorbar(
        F,
        np.maximum(obs, floor),
        yerr=[np.maximum(obs, floor) - np.maximum(lo, floor / 2), hi - obs],
        fmt="o",
        ms=4,
        capsize=2,
        label="observed (3-sigma interval)",
    )
    grid = np.geomspace(floor, 1.0, 50)
    ax.plot(grid, grid, color="0.5", ls="--", lw=1, label="observed = predicted")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlim(floor, 1.0)
    ax.set_ylim(floor / 2, 1.0)
    ax.set_xlabel("predicted F* (the grid's least failure probability)")
    ax.set_ylabel("observed failure frequency of the safest policy")
    ax.legend(fontsize=8, loc="upper left")
    ax.set_title(f"calibration, {int(rows[0]['runs']) if rows else 0} runs per state", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
