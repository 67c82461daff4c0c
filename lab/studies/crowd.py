"""The moving-world study behind the results part ``crowd``: T-MPC++'s protocol on the suite's ``crowd`` family, the
``patrol`` family's scheduled movers, step time against the number of agents, and the ``cv`` predictor's check.

Protocol (de Groot et al., T-RO 2024, on this toolkit's problem): the problem's layout with 4, 8 and 12 social-force
pedestrians, reactive and blind (``crowd`` instances 0-5: 0-2 reactive 4 / 8 / 12, 3-5 blind 4 / 8 / 12), every
solver on the same episodes (seeds) of every setting, each run 120 steps; per solver and setting: runs with an
agent collision (on the continuous motion), contacts begun while the robot moved (``v > 0.05`` m/s) per run, the
least gap to an agent, runs with a static-disc collision, and the closed-loop cost over the same seed's run without
the pedestrians (one agent-free run per solver and seed: every setting shares the layout).  ``patrol`` (instances
0-5, the suite's seeds ``10 i .. 10 i + 9``): runs touching a scheduled mover.  Step time against the number of
agents: blind crowds of 0 / 4 / 8 / 12, every solver in one process, side by side, seeds :data:`TIMING_SEEDS`.

The ``cv`` predictor's covariance (:mod:`mpc.agents.predict`: ``std0``, ``drift``, ``turn``) was fitted on blind
crowds of 8, seeds 1000-1009; :func:`calibration` checks it on the held-out seeds :data:`CALIBRATION_SEEDS`: per
horizon, the prediction error's p90, its per-axis RMS against the predicted ``s(tau)``, and how often the error
falls in the predicted 1-sigma and 2-sigma circles (39 % and 86 % for a calibrated isotropic normal).

Case sets (docs/design.md, "How to read the figures"), named here before any run: ``report`` (the part's: seeds
:data:`REPORT_SEEDS`), ``held-out`` (seeds 2000-2009) and ``tuning`` (seeds 1000-1009, on which the shield's agent
defaults were chosen); ``python -m lab.benchmarks.crowd`` runs any of them.
"""

from __future__ import annotations

import json
import time
from collections.abc import Mapping, Sequence
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np

#: the solvers of the protocol, in table order; ``agent_slots=0`` with the shield: the shield's agent term alone holds
#: the pedestrians (the MPC's own agent rows off), the variant the held-out seeds pointed to (docs/design.md)
SOLVERS = ("osqp-gpi", "osqp-gpi[shield=dp]", "osqp-gpi[shield=dp,agent_slots=0]", "ipopt", "osqp", "gpi", "baseline")
#: the crowd family's settings: instance -> (pedestrians, reactive)
SETTINGS = (0, 1, 2, 3, 4, 5)
#: the report set's episodes per setting (the same seeds for every setting and solver): 200, T-MPC++'s count
REPORT_SEEDS = tuple(range(200))
#: the results part's episodes: the report set's first 100, what fits the part's budget (about 35 min on 2 cores
#: with every MPC planning round the pedestrians; the 200 about an hour); ``--cases report`` runs all 200
PART_SEEDS = REPORT_SEEDS[:100]
CASES: dict[str, tuple[int, ...]] = {
    "report": REPORT_SEEDS,
    "held-out": tuple(range(2000, 2010)),
    "tuning": tuple(range(1000, 1010)),
}
#: the patrol family's report instances (seeds 10 i .. 10 i + 9 for instance i)
PATROL_INSTANCES = (0, 1, 2, 3, 4, 5)
PATROL_SEEDS = 10
#: step time against the number of agents: blind crowds (and none), these seeds, one process
TIMING_COUNTS = (0, 4, 8, 12)
TIMING_SEEDS = (0, 1, 2)
#: the cv predictor's held-out check: blind crowds of 8, these seeds, these look-aheads (seconds)
CALIBRATION_SEEDS = tuple(range(2000, 2010))
CALIBRATION_TAUS = (0.5, 1.0, 2.0, 5.0)
#: the quick version: reactive and blind 8, two seeds, short runs; one patrol instance
QUICK: dict[str, Any] = {"settings": (1, 4), "seeds": (0, 1), "steps": 30, "patrol": (0,), "patrol_seeds": 1}
#: seeds a worker's job runs (one controller built per job)
CHUNK = 50
#: the figure's episode: blind 8, this seed, unshielded and shielded
FIGURE_CASE = (4, 3)


def crowd_scenario(instance: int, steps: int | None = None) -> Any:
    """The ``crowd`` family's instance (``steps``: shortened)."""
    from mpc.suite.families import generate

    sc = generate("crowd", instance)
    return sc.replace(steps=steps) if steps else sc


def run_record(run: Any) -> dict[str, Any]:
    """The figures of one run the tables read."""
    m = run.metrics
    keys = (
        "closed_loop_cost", "collisions", "agent_collisions", "agent_contacts", "agent_contacts_moving",
        "min_agent_distance", "agent_collisions_movers", "agent_contacts_moving_movers",
    )  # fmt: skip
    out = {k: float(m[k]) if k in m else None for k in keys}
    out.update(seed=int(run.seed), interventions=int(run.extras_summary.get("shield_interventions", 0)))
    return out


def _job(job: tuple[str, int, bool, str, tuple[int, ...], int | None]) -> list[dict[str, Any]]:
    """One ``(family, instance, agent-free, solver, seeds, steps)`` job: its runs' records (one controller built)."""
    from mpc.experiments import solver_spec, variant_options
    from mpc.experiments.agents import agent_free
    from mpc.registry import make_controller
    from mpc.simulate import simulate
    from mpc.suite.families import generate

    family, instance, free, solver, seeds, steps = job
    sc = generate(family, instance)
    sc = sc.replace(steps=steps) if steps else sc
    if free:
        sc = agent_free(sc)
    spec = solver_spec(solver)
    c = make_controller(spec.solver, sc, **dict(variant_options(spec)))
    return [run_record(simulate(sc, c, seed=s)) for s in seeds]


def run_jobs(jobs: Sequence[tuple], workers: int = 1) -> list[list[dict[str, Any]]]:
    """The jobs' records on ``workers`` processes (in the jobs' order)."""
    if workers > 1 and len(jobs) > 1:
        with ProcessPoolExecutor(max_workers=workers) as pool:
            return list(pool.map(_job, jobs))
    return [_job(j) for j in jobs]


def chunks(seeds: Sequence[int], size: int = CHUNK) -> list[tuple[int, ...]]:
    """The seeds in runs of ``size``."""
    s = list(seeds)
    return [tuple(s[i : i + size]) for i in range(0, len(s), size)]


def protocol(
    settings: Sequence[int], seeds: Sequence[int], solvers: Sequence[str] = SOLVERS, steps: int | None = None,
    workers: int = 1, free: bool = True,
) -> dict[str, Any]:  # fmt: skip
    """Every solver on every setting and seed, and (``free``) the agent-free runs of the same seeds.

    Returns
    -------
    dict
        ``records``: ``{setting: {solver: [run records]}}``; ``free``: ``{solver: [records]}``; ``wall_s``.
    """
    t0 = time.perf_counter()
    jobs = [("crowd", int(i), False, s, c, steps) for s in solvers for i in settings for c in chunks(seeds)]
    if free:  # every setting shares the layout: one agent-free run per solver and seed
        jobs += [("crowd", int(settings[0]), True, s, c, steps) for s in solvers for c in chunks(seeds)]
    out: dict[str, Any] = {"records": {str(i): {s: [] for s in solvers} for i in settings}, "free": {}}
    for job, recs in zip(jobs, run_jobs(jobs, workers), strict=True):
        _, instance, twin, solver, _, _ = job
        if twin:
            out["free"].setdefault(solver, []).extend(recs)
        else:
            out["records"][str(instance)][solver].extend(recs)
    out["wall_s"] = time.perf_counter() - t0
    return out


def summarize(records: Sequence[Mapping[str, Any]], free: Sequence[Mapping[str, Any]] | None) -> dict[str, Any]:
    """One solver on one setting: the protocol's figures (module docstring)."""
    r = list(records)
    cost = np.array([x["closed_loop_cost"] for x in r])
    out: dict[str, Any] = {
        "runs": len(r),
        "runs_with_agent_collision": int(sum(x["agent_collisions"] > 0 for x in r)),
        "runs_with_moving_contact": int(sum(x["agent_contacts_moving"] > 0 for x in r)),
        "moving_contacts_per_run": float(np.mean([x["agent_contacts_moving"] for x in r])),
        "contacts_per_run": float(np.mean([x["agent_contacts"] for x in r])),
        "min_agent_distance": float(min(x["min_agent_distance"] for x in r)),
        "runs_with_static_collision": int(sum(x["collisions"] > 0 for x in r)),
        "runs_with_mover_collision": int(sum((x["agent_collisions_movers"] or 0) > 0 for x in r)),
        "cost": float(cost.mean()),
        "interventions_per_run": float(np.mean([x["interventions"] for x in r])),
    }
    if free:
        by_seed = {x["seed"]: x["closed_loop_cost"] for x in free}
        twin = np.array([by_seed[x["seed"]] for x in r])
        out["cost_vs_agent_free"] = float(cost.sum() / twin.sum())
    return out


def protocol_table(data: Mapping[str, Any]) -> dict[str, dict[str, dict[str, Any]]]:
    """``{setting: {solver: summarize(...)}}`` of :func:`protocol`'s output."""
    free = data.get("free", {})
    rows = data["records"].items()
    return {i: {s: summarize(recs, free.get(s)) for s, recs in by_solver.items()} for i, by_solver in rows}


def patrol(
    instances: Sequence[int], seeds: int, solvers: Sequence[str] = SOLVERS, steps: int | None = None, workers: int = 1
) -> dict[str, Any]:
    """Every solver on the patrol instances (seeds ``seeds i .. seeds i + seeds - 1``) and their agent-free twins:
    ``summary`` ``{solver: summarize(...)}`` over all instances, and the instances' movers (kind, count)."""
    from mpc.suite.families import generate, patrol_kind

    t0 = time.perf_counter()
    jobs = [
        ("patrol", int(i), twin, s, tuple(range(seeds * int(i), seeds * (int(i) + 1))), steps)
        for i in instances
        for s in solvers
        for twin in (False, True)
    ]
    recs: dict[str, list] = {s: [] for s in solvers}
    free: dict[str, list] = {s: [] for s in solvers}
    for job, r in zip(jobs, run_jobs(jobs, workers), strict=True):
        (free if job[2] else recs)[job[3]].extend(r)
    table = {s: summarize(recs[s], None) for s in solvers}
    for s in solvers:  # each run's twin: the same instance and seed without its movers
        twin = sum(x["closed_loop_cost"] for x in free[s])
        table[s]["cost_vs_agent_free"] = float(sum(x["closed_loop_cost"] for x in recs[s]) / twin) if twin else None
    movers = {str(i): {"kind": patrol_kind(int(i)), "movers": len(generate("patrol", int(i)).agents)}
              for i in instances}  # fmt: skip
    return {"summary": table, "instances": movers, "wall_s": time.perf_counter() - t0}


def timing(solvers: Sequence[str] = SOLVERS, seeds: Sequence[int] = TIMING_SEEDS, steps: int | None = None) -> dict:
    """Step times against the number of agents, one process, side by side: every solver on blind crowds of
    :data:`TIMING_COUNTS` pedestrians (0: the layout alone), the counts interleaved seed by seed.

    Returns
    -------
    dict
        ``{solver: {count: {"median", "p99", "steps"}}}`` (milliseconds).
    """
    from mpc.agents.spec import Crowd
    from mpc.experiments import solver_spec, variant_options
    from mpc.registry import make_controller
    from mpc.simulate import simulate

    base = crowd_scenario(3, steps).replace(crowd=None)
    scenes = {n: base.replace(crowd=Crowd(count=n, reactive=False)) if n else base for n in TIMING_COUNTS}
    out: dict[str, dict[str, dict[str, float]]] = {}
    for solver in solvers:
        spec = solver_spec(solver)
        ctrls = {n: make_controller(spec.solver, sc, **dict(variant_options(spec))) for n, sc in scenes.items()}
        times: dict[int, list[np.ndarray]] = {n: [] for n in scenes}
        for seed in seeds:
            for n, sc in scenes.items():
                times[n].append(simulate(sc, ctrls[n], seed=int(seed)).step_ms)
        out[solver] = {}
        for n, t in times.items():
            all_t = np.concatenate(t)
            out[solver][str(n)] = {
                "median": float(np.median(all_t)), "p99": float(np.percentile(all_t, 99)), "steps": int(all_t.size)
            }  # fmt: skip
    return out


def calibration(seeds: Sequence[int] = CALIBRATION_SEEDS, count: int = 8, steps: int = 240) -> dict[str, Any]:
    """The ``cv`` predictor against blind walkers (module docstring): per look-ahead ``tau``, ``p90_m`` (the error's
    90th percentile), ``rms_axis_m`` (its per-axis RMS), ``predicted_std_m`` (``s(tau)``), ``inside_1sigma`` and
    ``inside_2sigma`` (shares of errors within ``s`` and ``2 s``), ``samples``; walkers that respawn within the
    look-ahead are left out."""
    from mpc.agents.predict import ConstantVelocity
    from mpc.agents.spec import Crowd

    cv = ConstantVelocity()
    sc = crowd_scenario(4).replace(crowd=Crowd(count=count, reactive=False), steps=steps)
    dt = sc.dt
    lags = [int(round(t / dt)) for t in CALIBRATION_TAUS]
    errs: dict[int, list[np.ndarray]] = {h: [] for h in lags}
    for seed in seeds:
        world = sc.agent_world()
        assert world is not None
        world.reset(int(seed))
        ps, vs = [world.snapshot().positions], [world.snapshot().velocities]
        jumped = []
        for _ in range(steps):
            m = world.advance((10.0, 10.0), (10.0, 10.0))  # the robot far outside: the walkers are blind anyway
            ps.append(m.agents[-1])
            vs.append(m.velocities[-1] if m.velocities is not None else vs[-1])
            jumped.append(m.jumps.any(axis=0) if m.jumps is not None else np.zeros(world.n, bool))
        P, V, J = np.array(ps), np.array(vs), np.array(jumped)
        for h in lags:
            for k in range(steps - h):
                ok = ~J[k : k + h].any(axis=0)
                errs[h].append(np.linalg.norm(P[k + h, ok] - (P[k, ok] + h * dt * V[k, ok]), axis=1))
    out = {}
    for tau, h in zip(CALIBRATION_TAUS, lags, strict=True):
        e = np.concatenate(errs[h])
        s = float(cv.std(np.array(tau)))
        out[f"{tau:g}"] = {
            "p90_m": float(np.percentile(e, 90)),
            "rms_axis_m": float(np.sqrt(np.mean(e**2) / 2)),
            "predicted_std_m": s,
            "inside_1sigma": float(np.mean(e <= s)),
            "inside_2sigma": float(np.mean(e <= 2 * s)),
            "samples": int(e.size),
        }
    return {"seeds": list(map(int, seeds)), "count": count, "steps": steps, "taus": out}


def figure_runs(instance: int, seed: int, steps: int | None = None) -> list[Any]:
    """The figure's runs: ``osqp-gpi`` unshielded and shielded on one episode."""
    from mpc.registry import make_controller
    from mpc.simulate import simulate

    sc = crowd_scenario(instance, steps)
    return [simulate(sc, make_controller("osqp-gpi", sc, **o), seed=seed) for o in ({}, {"shield": "dp"})]


def write_figure(runs: Sequence[Any], path: Path) -> Path:
    """The runs side by side over their scene: the agents' paths, the contacts, the robot's path."""
    from mpc.io import atomic_write
    from mpc.plots import draw_agents, draw_run, draw_scene, new_figure

    fig = new_figure(figsize=(5.2 * len(runs), 5.4))
    for ax, run, name in zip(fig.subplots(1, len(runs), squeeze=False)[0], runs, ("unshielded", "shield=dp"),
                             strict=True):  # fmt: skip
        draw_scene(ax, run.scenario, run.steps)
        draw_agents(ax, run)
        draw_run(ax, run, headings=False)
        m = run.metrics
        ax.set_title(
            f"{run.solver} {name}, seed {run.seed}: {m['agent_contacts_moving']} contacts while moving, "
            f"{m['agent_contacts']} in all",
            fontsize=8,
        )
        ax.legend(loc="upper right", fontsize=6)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    return atomic_write(path, lambda p: fig.savefig(p, format="png", dpi=90))


def dump(data: Mapping[str, Any]) -> str:
    """The study's numbers as JSON text."""
    return json.dumps(data, indent=1, default=float)
