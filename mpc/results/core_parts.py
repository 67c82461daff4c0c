"""The core parts of the results page, one per README table, registered in page order.

Every solver list, seed count and family list is a module-level constant, so a table's
set-up changes in one place.  Each part has a full and a quick version (:attr:`Context.quick`:
:data:`QUICK_STEPS` steps, a seed or two, one instance); timing tables run in one process,
side by side (their ``workers`` is 1 whatever the context says), the others may use
``ctx.workers`` processes.  The GPI solve benchmark (which needs ``dp`` itself) is
registered by :func:`dp.results.register`.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ..controllers.budget import Cut
from ..scenario import Scenario, load_scenario
from .core import (
    Context,
    Part,
    PartOutput,
    ResultsError,
    Snippet,
    block,
    leaders,
    pct,
    quote,
    ratio,
    register_part,
    register_snippet,
    seeds_text,
    table,
)

QUICK_STEPS = 30
SCENARIOS = Path(__file__).resolve().parents[2] / "scenarios"

#: the MPCs guided by GPI (mpc.controllers.guide; registered by the dp plugin)
GUIDED = ("osqp-gpi", "osqp-sqp-gpi", "ipopt-gpi")
COMPARE_SOLVERS = ("baseline", "ipopt", "fatrop", "osqp", "osqp-sqp", "gpi", *GUIDED)
COMPARE_SEEDS = 20
#: the README's picture: this solver's run at the first seed, the frame at this step (beside the first disc)
STILL_SOLVER, STILL_STEP = "osqp-gpi", 54
ORACLE_SOLVERS = COMPARE_SOLVERS
TAILS_SOLVERS = ("osqp", "ipopt", *GUIDED)
TAILS_BUDGETED = ("osqp[step_qps=4,step_iters=600]",)
#: (solver, --max-step-ms): None runs without a deadline and counts the steps over 5 ms
DEADLINES: tuple[tuple[str, float | None], ...] = (("osqp", None), ("osqp", 1.0), ("fatrop", 3.0), ("ipopt", 3.0))
DEADLINE_SEEDS = (10, 20)  # first seed, count
DEADLINE_FREE_LIMIT_MS = 5.0
#: a deadline on the trap families (5 instances x 10 seeds, one process): solver, --max-step-ms
DEADLINE_SUITE: tuple[str, float] = ("ipopt", 8.0)
GPI_SCENARIO_SOLVERS = ("gpi", "ipopt")
#: (scenario file under scenarios/ or None for the default, seeds from 0)
GPI_SCENARIOS: tuple[tuple[str | None, int], ...] = (
    (None, 20),
    ("corner.toml", 10),
    ("gpi/s_curve.toml", 10),
    ("gpi/square_loop.toml", 10),
    ("gpi/zigzag.toml", 10),
    ("far_start.toml", 10),
    ("gpi/far_1m.toml", 10),
    ("gpi/far_2m.toml", 10),
)
REACH_M = 0.3
RELIABILITY_SOLVERS = ("ipopt", "osqp", "gpi", *GUIDED)
RELIABILITY_NOISE: tuple[tuple[str, str | None], ...] = (("1x", None), ("2x", "noise_2x.toml"), ("3x", "noise_3x.toml"))
RELIABILITY_SEEDS = 100  # from seed 0
SUITE_SOLVERS = ("osqp", "ipopt", "gpi", *GUIDED)
#: the trap table; osqp-gpi[candidates=true] says what candidate plans add to a guide
TRAP_SOLVERS = (
    "gpi",
    "osqp",
    "ipopt",
    "osqp[terminal=gpi]",
    "ipopt[terminal=gpi]",
    *GUIDED,
    "osqp-gpi[candidates=true]",
)
TRAP_FAMILIES = ("on-path", "field", "gate", "crossing", "waypoints")
TRAP_COST_FAMILIES = ("on-path", "field", "gate", "crossing")
TRAP_INSTANCES, TRAP_SEEDS = 5, 10
TRAP_YARDSTICK = "gpi"
#: an option to know, on the same runs, in a table of its own beside osqp[terminal=gpi] and gpi: two QPs a step
TRAP_OPTIONS = ("osqp[terminal=gpi,sqp_iters=2,eps_abs=0.001,eps_rel=0.001]",)
TRAP_OPTIONS_BESIDE = ("osqp[terminal=gpi]", "gpi")
#: the course report's (docs/problem.md) (Q, q, R, T) -> (average step [ms], final error); Q = 30 made its IPOPT fail
COURSE_REPORT: dict[tuple[int, int, int, int], tuple[float, float]] = {
    (10, 10, 5, 10): (184.35, 103.03),
    (10, 10, 5, 15): (426.16, 102.30),
    (10, 10, 5, 25): (1313.36, 103.10),
    (20, 10, 5, 10): (194.69, 81.24),
    (10, 80, 5, 10): (192.08, 87.09),
    (10, 30, 15, 10): (172.65, 154.03),
}
COURSE_FAILED = ((30, 10, 5, 10),)
COURSE_SOLVER = "ipopt"
CHANCE_SOLVERS = ("osqp", "ipopt")
CHANCE_SEEDS = (10, 8)  # first seed, count
CHANCE_FAMILY_SOLVERS = ("ipopt", "ipopt[risk=none]", "osqp", "osqp[risk=none]")
CHANCE_FAMILY_INSTANCES, CHANCE_FAMILY_SEEDS = 5, 4
MARGIN_SOLVER = "fatrop[risk=none]"
#: (noise scale, safety margin) cells
MARGIN_CELLS = (
    (1, 0.0),
    (1, 0.05),
    (1, 0.1),
    (1, 0.15),
    (1, 0.2),
    (1, 0.25),
    (2, 0.15),
    (2, 0.25),
    (3, 0.15),
    (3, 0.25),
)
MARGIN_SEEDS = 20  # from seed 0


# ----------------------------------------------------------------------------- helpers
def scenario_file(name: str) -> Path:
    """A file of the checkout's ``scenarios/`` folder.

    Parameters
    ----------
    name : str
        Its path under ``scenarios/``.

    Returns
    -------
    Path
        The file.

    Raises
    ------
    ResultsError
        When it is not there (an installed package without its checkout).
    """
    path = SCENARIOS / name
    if not path.is_file():
        raise ResultsError(f"{path}: not found; the results need the checkout's scenarios/ folder")
    return path


def default_scenario(ctx: Context) -> Scenario:
    """The default scenario, shortened to :data:`QUICK_STEPS` in a quick run.

    Parameters
    ----------
    ctx : Context
        The run's context.

    Returns
    -------
    Scenario
        The scenario.
    """
    sc = Scenario.default()
    return sc.replace(steps=QUICK_STEPS) if ctx.quick else sc


def steps_flag(ctx: Context) -> str:
    """`` --steps 30`` in a quick run, else nothing (for the commands shown).

    Parameters
    ----------
    ctx : Context
        The run's context.

    Returns
    -------
    str
        The flag's text.
    """
    return f" --steps {QUICK_STEPS}" if ctx.quick else ""


def _seed_count(ctx: Context, full: int, quick: int = 1) -> int:
    return quick if ctx.quick else full


def _slim(agg: Mapping[str, Any]) -> dict[str, Any]:
    """The numbers of a :func:`mpc.experiments.aggregate` entry that the tables use."""
    return {
        "runs": agg["runs"],
        "seeds": agg["seeds"],
        "final_error": agg["final_error"]["mean"],
        "rms": agg["rms_position_error"]["mean"],
        "cost": agg["closed_loop_cost"]["mean"],
        "cost_std": agg["closed_loop_cost"]["std"],
        "collisions": agg["collisions"]["total"],
        "failures": agg["solver_failures"]["total"],
        "min_clearance": agg["min_clearance"],
        "step_median_ms": agg["step_time_ms"]["median"],
        "step_p95_ms": agg["step_time_ms"]["p95"],
        "oracle_ratio": agg["oracle_ratio"],
    }


def _labels(names: Sequence[str]) -> str:
    return ",".join(names)


# ----------------------------------------------------------------------------- compare
def compare_reading(rows: Mapping[str, Mapping[str, Any]], yardstick: str = "ipopt") -> str:
    """What the comparison table says: each solver's cost and median step against ``yardstick``'s.

    Parameters
    ----------
    rows : mapping
        Per label, :func:`_slim`'s numbers.
    yardstick : str
        The label the others are compared with (the exact NLP); the lowest-cost one if absent.

    Returns
    -------
    str
        One paragraph.
    """
    if yardstick not in rows:
        yardstick = min(rows, key=lambda k: rows[k]["cost"])
    y = rows[yardstick]
    cmp = [
        f"{label} {pct(r['cost'], y['cost'])} at {ratio(r['step_median_ms'], y['step_median_ms'])} its median step "
        f"({r['step_median_ms']:.3f} ms)"
        for label, r in rows.items()
        if label != yardstick
    ]
    hits = [f"{label} {r['collisions']}" for label, r in rows.items() if r["collisions"]]
    fails = [f"{label} {r['failures']}" for label, r in rows.items() if r["failures"]]
    best = min(rows, key=lambda k: rows[k]["cost"])
    return (
        f"Mean closed-loop cost against {yardstick}'s ({y['cost']:.1f}, median step {y['step_median_ms']:.3f} ms): "
        + "; ".join(cmp)
        + f". Lowest mean cost: {best}. Collisions (steps, all runs): {', '.join(hits) if hits else 'none'}; "
        f"failed solver steps: {', '.join(fails) if fails else 'none'}."
    )


def run_compare(ctx: Context) -> PartOutput:
    """The ``compare`` part: the solvers side by side on the default scenario, with the four figures.

    Parameters
    ----------
    ctx : Context
        The run's context.

    Returns
    -------
    PartOutput
        The table, its reading, the figures and the numbers.
    """
    from ..experiments import compare

    sc = default_scenario(ctx)
    n = _seed_count(ctx, COMPARE_SEEDS, 2)
    result = compare(sc, list(COMPARE_SOLVERS), n)  # serial: the step-time columns compare within the table
    files = result.write(ctx.folder)
    files["still"] = _still(sc, STILL_SOLVER, result.seeds[0], ctx.folder / "still.png")
    rows = {label: _slim(a) for label, a in result.solvers.items()}
    md = result.markdown().strip()
    return PartOutput(
        blocks=(block(md, compare_reading(rows)),),
        commands=(
            f"mpc-track compare --solvers {_labels(COMPARE_SOLVERS)} --seeds {n}{steps_flag(ctx)} --out compare",
        ),
        data={"scenario": sc.name, "steps": sc.steps, "seeds": result.seeds, "solvers": rows},
        figures=tuple(files[k] for k in ("still", "trajectories", "position_error", "step_times", "tradeoff")),
        snippets={"compare": md},
    )


def _still(sc: Scenario, solver: str, seed: int, path: Path) -> Path:
    """One frame of ``solver``'s run on ``sc`` at ``seed`` (its plan, and a guide's beside it): the README's picture."""
    from ..animate import still_frame
    from ..registry import make_controller
    from ..simulate import simulate

    run = simulate(sc, make_controller(solver, sc), seed=seed, record_plans=True)
    return still_frame(run, path, step=min(STILL_STEP, run.steps))


# ----------------------------------------------------------------------------- oracle
def run_oracle(ctx: Context) -> PartOutput:
    """The ``oracle`` part: the whole-run optimum (three ways) and the noise-free comparison's ratios.

    Parameters
    ----------
    ctx : Context
        The run's context.

    Returns
    -------
    PartOutput
        Two tables and their readings.
    """
    from ..experiments import compare
    from ..oracle import OracleSettings, solve_oracle

    sc = default_scenario(ctx)
    oracles = {
        "unwrapped heading (the yardstick)": solve_oracle(sc),
        "--margin 0": solve_oracle(sc.replace(safety_margin=0.0)),
        "--heading raw": solve_oracle(sc, OracleSettings(heading="raw")),
    }
    o = oracles["unwrapped heading (the yardstick)"]
    rows_o = {
        k: {
            "status": v.status,
            "iterations": v.iterations,
            "solve_s": v.solve_time_s,
            "cost": v.cost,
            "rms": v.result.metrics["rms_position_error"],
        }
        for k, v in oracles.items()
    }
    t1 = table(
        ["oracle", "IPOPT status", "iterations", "solve [s]", "closed-loop cost", "RMS [m]"],
        [
            [k, r["status"], r["iterations"], f"{r['solve_s']:.2f}", f"{r['cost']:.2f}", f"{r['rms']:.4f}"]
            for k, r in rows_o.items()
        ],
    )
    raw = rows_o["--heading raw"]["cost"]
    r1 = (
        f"The noise-free whole-run optimum ({sc.steps} controls in one NLP) costs {o.cost:.2f} "
        f"(RMS {rows_o['unwrapped heading (the yardstick)']['rms']:.4f} m, {o.status}); without the safety margin "
        f"{rows_o['--margin 0']['cost']:.2f}; posed with the raw reference heading, which jumps by 2 pi, IPOPT stops "
        f"at {raw:.2f} ({ratio(raw, o.cost, 2)} the yardstick)."
    )
    cmp = compare(sc, list(ORACLE_SOLVERS), noise=False, oracle=False)
    rows = {}
    for label, a in cmp.solvers.items():
        c = a["closed_loop_cost"]["mean"]
        rows[label] = {"cost": c, "ratio": c / o.cost, "rms": a["rms_position_error"]["mean"]}
    t2 = table(
        ["solver", "closed-loop cost", "/ oracle", "RMS [m]"],
        [[k, f"{r['cost']:.1f}", f"{r['ratio']:.4f}", f"{r['rms']:.4f}"] for k, r in rows.items()],
    )
    mpcs = {k: r for k, r in rows.items() if k != "baseline"}
    best, worst = min(mpcs, key=lambda k: mpcs[k]["ratio"]), max(mpcs, key=lambda k: mpcs[k]["ratio"])
    r2 = (
        f"Without noise (the controllers still plan for the scenario's noise: the chance constraints are on), the "
        f"receding-horizon controllers reach {mpcs[best]['ratio']:.4f} ({best}) to {mpcs[worst]['ratio']:.4f} "
        f"({worst}) times the whole-run optimum"
        + (f"; the baseline {rows['baseline']['ratio']:.3f}." if "baseline" in rows else ".")
    )
    sf = steps_flag(ctx)
    return PartOutput(
        blocks=(block(t1, r1), block(t2, r2, "Noise-free closed loop, cost / oracle cost:")),
        commands=(
            f"mpc-track oracle{sf}",
            f"mpc-track oracle --margin 0{sf}",
            f"mpc-track oracle --heading raw{sf}",
            f"mpc-track compare --solvers {_labels(ORACLE_SOLVERS)} --no-noise{sf}",
        ),
        data={"steps": sc.steps, "oracles": rows_o, "solvers": rows},
    )


# ----------------------------------------------------------------------------- horizon
def run_horizon(ctx: Context) -> PartOutput:
    """The ``horizon`` part: step time and cost against T, the scaling figure, the fatrop and RTI references.

    Parameters
    ----------
    ctx : Context
        The run's context.

    Returns
    -------
    PartOutput
        Four tables, their readings and the figure.
    """
    from . import horizon as h

    steps, seed = ctx.pick(240, QUICK_STEPS), 10
    horizons = ctx.pick(h.HORIZONS, h.QUICK_HORIZONS)
    solvers = h.horizon_solvers()
    results = h.sweep_horizons(solvers, horizons, steps, seed)
    ctx.folder.mkdir(parents=True, exist_ok=True)
    fig = h.scaling_figure(results, seed, ctx.folder / "scaling.png")
    fat = h.fatrop_rows(horizons, steps, seed)
    rti = h.rti_reference(steps, seed)
    hz = " ".join(map(str, horizons))
    common = f"--horizons {hz} --steps {steps} --seed {seed}"
    return PartOutput(
        blocks=(
            block(h.time_table(results), "", f"Median / p95 step (ms), default scenario, seed {seed}, {steps} steps:"),
            block(h.cost_table(results), h.reading(results), "Closed-loop cost (collisions) in the same runs:"),
            block(
                h.fatrop_table(fat),
                h.fatrop_reading(fat),
                "fatrop against a plain fatrop OCP of the same problem (both with the fixed margin, one plan):",
            ),
            block(
                h.rti_table(rti),
                h.rti_reading(rti),
                f"osqp against a plain hand-written RTI of the same QP (T = 10, seed {seed}):",
            ),
        ),
        commands=(
            f"python benchmarks/benchmark_qp.py --solvers {_labels(solvers)} {common} --plot scaling.png",
            f"python benchmarks/benchmark_qp.py {common} --fatrop-reference --references-only",
            f"python benchmarks/benchmark_qp.py --steps {steps} --seed {seed} --rti-reference --references-only",
        ),
        data={
            "steps": steps,
            "seed": seed,
            "solvers": {s: {str(T): r for T, r in by_T.items()} for s, by_T in results.items()},
            "fatrop_reference": {str(T): r for T, r in fat.items()},
            "rti_reference": rti,
        },
        figures=(fig,),
    )


# ----------------------------------------------------------------------------- tails
def tail_stats(result: Any) -> dict[tuple[str, str], dict[str, Any]]:
    """Pooled step-time tails of a suite result per (family or ``all``, solver).

    Parameters
    ----------
    result : mpc.suite.runner.SuiteResult
        The suite's runs.

    Returns
    -------
    dict
        ``{(family, solver): {median, p99, max, steps, collisions}}``; a pair that did not run is absent.
    """
    pooled: dict[tuple[str, str], list[np.ndarray]] = {}
    collisions: dict[tuple[str, str], int] = {}
    for r in result.runs:
        if r.result is None:
            continue
        for key in ((r.family, r.solver), ("all", r.solver)):
            pooled.setdefault(key, []).append(np.asarray(r.result.step_ms))
            collisions[key] = collisions.get(key, 0) + int(r.result.metrics["collisions"])
    out = {}
    for key, chunks in pooled.items():
        ms = np.concatenate(chunks)
        out[key] = {
            "median": float(np.median(ms)),
            "p99": float(np.percentile(ms, 99)),
            "max": float(ms.max()),
            "steps": int(ms.size),
            "collisions": collisions[key],
        }
    return out


def tail_table(families: Sequence[str], solvers: Sequence[str], stats: Mapping[tuple[str, str], Any]) -> str:
    """Median / p99 / max (collisions) per family (rows, then ``all``) and solver (columns).

    Parameters
    ----------
    families, solvers : sequence of str
        Rows and columns.
    stats : mapping
        :func:`tail_stats`'s result.

    Returns
    -------
    str
        The markdown table.
    """
    rows = []
    for fam in [*families, "all"]:
        cells = []
        for s in solvers:
            t = stats.get((fam, s))
            cells.append(
                "n/a" if t is None else f"{t['median']:.2f} / {t['p99']:.2f} / {t['max']:.2f} ({t['collisions']})"
            )
        rows.append([fam, *cells])
    return table(["family", *(f"{s}: median / p99 / max ms (collisions)" for s in solvers)], rows)


def tail_reading(families: Sequence[str], solvers: Sequence[str], stats: Mapping[tuple[str, str], Any]) -> str:
    """Each solver's pooled median, its worst family's p99 and its largest step.

    Parameters
    ----------
    families, solvers : sequence of str
        The table's rows and columns.
    stats : mapping
        :func:`tail_stats`'s result.

    Returns
    -------
    str
        One paragraph.
    """
    parts = []
    for s in solvers:
        fam = [(f, stats[f, s]) for f in families if (f, s) in stats]
        if not fam:
            continue
        worst = max(fam, key=lambda x: x[1]["p99"])
        top = max(fam, key=lambda x: x[1]["max"])
        parts.append(
            f"{s}: median {stats['all', s]['median']:.2f} ms, p99 up to {worst[1]['p99']:.2f} ms ({worst[0]}), "
            f"largest step {top[1]['max']:.2f} ms ({top[0]}), {stats['all', s]['collisions']} collisions"
        )
    return "Pooled over each family's steps: " + "; ".join(parts) + "."


def run_tails(ctx: Context) -> PartOutput:
    """The ``tails`` part: the worst step per suite family, with and without osqp's per-step budget.

    Parameters
    ----------
    ctx : Context
        The run's context.

    Returns
    -------
    PartOutput
        Two tables and their readings.
    """
    from ..suite.runner import run_suite

    steps = ctx.pick(None, QUICK_STEPS)
    solvers = [*TAILS_SOLVERS, *TAILS_BUDGETED]
    result = run_suite(solvers, "all", instances=1, seeds=1, first_seed=0, steps=steps)
    stats = tail_stats(result)
    fams = result.families
    sf = steps_flag(ctx)
    return PartOutput(
        blocks=(
            block(tail_table(fams, TAILS_SOLVERS, stats), tail_reading(fams, TAILS_SOLVERS, stats)),
            block(
                tail_table(fams, TAILS_BUDGETED, stats),
                tail_reading(fams, TAILS_BUDGETED, stats),
                "With a per-step budget (the same runs; what does not fit carries over to the next step):",
            ),
        ),
        commands=(
            f"python benchmarks/benchmark_tail.py --solvers {_labels(TAILS_SOLVERS)}{sf}",
            f"python benchmarks/benchmark_tail.py --solvers {quote(_labels(TAILS_BUDGETED))}{sf}",
        ),
        data={
            "families": fams,
            "steps": steps,
            "stats": {f"{fam}/{s}": v for (fam, s), v in stats.items()},
        },
    )


# ----------------------------------------------------------------------------- deadline
def deadline_row(solver: str, max_step_ms: float | None, seeds: Sequence[int], scenario: Scenario) -> dict[str, Any]:
    """One solver under a deadline: a fresh controller per seed, every step's wall time pooled.

    Parameters
    ----------
    solver : str
        A registered name.
    max_step_ms : float or None
        The deadline (None: none, and the steps over :data:`DEADLINE_FREE_LIMIT_MS` are counted).
    seeds : sequence of int
        The noise seeds.
    scenario : Scenario
        The scenario.

    Returns
    -------
    dict
        ``steps``, ``median``, ``p99``, ``max``, ``limit`` (the step time counted as over), ``over``,
        ``largest_over``, ``cut``, ``collisions``, ``mean_cost``.
    """
    from ..controllers.budget import DEADLINE_OVERHEAD_MS
    from ..registry import make_controller
    from ..simulate import simulate

    limit = DEADLINE_FREE_LIMIT_MS if max_step_ms is None else max_step_ms + DEADLINE_OVERHEAD_MS
    ms, cut, collisions, costs = [], 0, 0, []
    for seed in seeds:
        run = simulate(scenario, make_controller(solver, scenario), seed=seed, max_step_ms=max_step_ms)
        ms.append(run.step_ms)
        collisions += run.metrics["collisions"]
        costs.append(run.metrics["closed_loop_cost"])
        cut += sum(c is Cut.DEADLINE for c in run.cut_by)
    steps = np.concatenate(ms)
    over = steps[steps > limit]
    return {
        "solver": solver,
        "max_step_ms": max_step_ms,
        "steps": int(steps.size),
        "median": float(np.median(steps)),
        "p99": float(np.percentile(steps, 99)),
        "max": float(steps.max()),
        "limit": limit,
        "over": int(over.size),
        "largest_over": float(over.max()) if over.size else None,
        "cut": int(cut),
        "collisions": int(collisions),
        "mean_cost": float(np.mean(costs)),
    }


def deadline_table(rows: Sequence[Mapping[str, Any]]) -> str:
    """The deadline rows as a markdown table.

    Parameters
    ----------
    rows : sequence of mapping
        :func:`deadline_row` results.

    Returns
    -------
    str
        The table.
    """
    body = []
    for r in rows:
        over = f"{r['over']} over {r['limit']:g} ms" + (f" (largest {r['largest_over']:.2f})" if r["over"] else "")
        body.append(
            [
                r["solver"],
                "none" if r["max_step_ms"] is None else f"{r['max_step_ms']:g}",
                r["steps"],
                f"{r['median']:.2f} / {r['p99']:.2f} / {r['max']:.2f}",
                over,
                r["cut"],
                r["collisions"],
                f"{r['mean_cost']:.1f}",
            ]
        )
    head = [
        "solver",
        "--max-step-ms",
        "steps",
        "median / p99 / max [ms]",
        "steps over",
        "cut",
        "collisions",
        "mean cost",
    ]
    return table(head, body)


def run_deadline(ctx: Context) -> PartOutput:
    """The ``deadline`` part: does every step return within its deadline plus the stated overhead?

    Parameters
    ----------
    ctx : Context
        The run's context.

    Returns
    -------
    PartOutput
        The table and its reading.
    """
    from ..controllers.budget import DEADLINE_OVERHEAD_MS
    from ..suite.runner import run_suite

    sc = default_scenario(ctx)
    first, n = DEADLINE_SEEDS[0], _seed_count(ctx, DEADLINE_SEEDS[1])
    seeds = range(first, first + n)
    rows = [deadline_row(s, d, seeds, sc) for s, d in DEADLINES]
    parts = []
    for r in rows:
        d = "no deadline" if r["max_step_ms"] is None else f"{r['max_step_ms']:g} ms"
        parts.append(
            f"{r['solver']} at {d}: largest step {r['max']:.2f} ms, {r['over']} of {r['steps']} over "
            f"{r['limit']:g} ms, {r['cut']} cut, {r['collisions']} collisions, mean cost {r['mean_cost']:.1f}"
        )
    reading = (
        f"Default scenario, seeds {seeds_text(seeds)}, wall clock (a deadline is honoured in CPU time; the stated "
        f"overhead is {DEADLINE_OVERHEAD_MS:g} ms): " + "; ".join(parts) + "."
    )
    sf = steps_flag(ctx)
    cmds = tuple(
        f"python benchmarks/benchmark_deadline.py --solver {s} --max-step-ms {'none' if d is None else f'{d:g}'} "
        f"--seed0 {first} --seeds {n}{sf}"
        for s, d in DEADLINES
    )
    solver, limit = DEADLINE_SUITE
    instances, fseeds = ctx.pick((TRAP_INSTANCES, TRAP_SEEDS), (1, 1))
    suite = run_suite(
        [solver], list_families(TRAP_FAMILIES), instances, fseeds, steps=ctx.pick(None, QUICK_STEPS), max_step_ms=limit
    )  # one process: a deadline's outcome depends on the load
    md2, data2 = family_table(suite, TRAP_FAMILIES, None, ())
    cut = sum(sum(c is Cut.DEADLINE for c in r.result.cut_by) for r in suite.runs if r.result is not None)
    steps_all = sum(r.result.steps for r in suite.runs if r.result is not None)
    d2 = data2[solver]
    reading2 = (
        f"{solver} at {limit:g} ms on the trap families ({instances} instance(s) x {fseeds} seed(s) each): "
        f"{d2['runs_with_collision']} of {d2['runs']} runs with a collision ({d2['collisions']} collisions), "
        f"{d2['stalled_runs']} stalled, {cut} of {steps_all} steps cut by the deadline."
    )
    cmds += (
        f"mpc-track suite --solvers {solver} --families {_labels(TRAP_FAMILIES)} --instances {instances} "
        f"--seeds {fseeds} --max-step-ms {limit:g}{sf}",
    )
    return PartOutput(
        blocks=(
            block(deadline_table(rows), reading),
            block(
                md2,
                reading2,
                "Under a deadline on the trap families: runs with a collision (collisions), stalls · mean cost:",
            ),
        ),
        commands=cmds,
        data={"rows": rows, "trap_families": {"solver": solver, "max_step_ms": limit, "cut": cut, **d2}},
    )


# ----------------------------------------------------------------------------- gpi-scenarios
def scenario_runs(scenario: Scenario, solvers: Sequence[str], seeds: Sequence[int], workers: int = 1) -> dict[str, Any]:
    """Every solver on ``scenario``'s seeds: mean cost, RMS, collisions, steps to reach the path, off-grid steps.

    Parameters
    ----------
    scenario : Scenario
        The scenario.
    solvers : sequence of str
        The solvers (the ratios in the table are to the last).
    seeds : sequence of int
        The noise seeds.
    workers : int
        Worker processes.

    Returns
    -------
    dict
        Per solver: ``cost``, ``rms``, ``collisions``, ``runs_with_collision``, ``reach_max``, ``reach_mean``,
        ``never`` (runs that never came within :data:`REACH_M`), ``off_grid``.
    """
    from ..experiments import compare

    result = compare(scenario, list(solvers), list(seeds), workers=workers)
    out: dict[str, Any] = {}
    for label, runs in result.runs.items():
        cost, rms, hits, reach, off = [], [], [], [], 0
        for run in runs:
            m = run.metrics
            err = np.linalg.norm(run.states[:, :2] - run.references[:, :2], axis=1)
            close = err < REACH_M
            cost.append(m["closed_loop_cost"])
            rms.append(m["rms_position_error"])
            hits.append(m["collisions"])
            reach.append(int(np.argmax(close)) if close.any() else -1)
            off += int(run.column("off_grid", 0.0).sum())
        r = np.array(reach)
        out[label] = {
            "cost": float(np.mean(cost)),
            "rms": float(np.mean(rms)),
            "collisions": int(sum(hits)),
            "runs_with_collision": int(sum(h > 0 for h in hits)),
            "reach_max": int(r.max()) if (r >= 0).any() else None,
            "reach_mean": float(r[r >= 0].mean()) if (r >= 0).any() else None,
            "never": int((r < 0).sum()),
            "off_grid": off,
        }
    return out


def _reach(r: Mapping[str, Any]) -> str:
    text = "-" if r["reach_max"] is None else str(r["reach_max"])
    return text + (f" ({r['never']} never)" if r["never"] else "")


def gpi_scenarios_table(rows: Mapping[str, Mapping[str, Any]], solvers: Sequence[str]) -> tuple[str, str]:
    """The ``gpi-scenarios`` table and its reading.

    Parameters
    ----------
    rows : mapping
        Per scenario name: ``seeds`` and ``solvers`` (:func:`scenario_runs`' result).
    solvers : sequence of str
        The columns; the ratios are the first's over the last's.

    Returns
    -------
    tuple of str
        The markdown table and its reading.
    """
    first, last = solvers[0], solvers[-1]
    head = [
        "scenario",
        "seeds",
        *(f"{s} cost / RMS [m] / collisions (runs)" for s in solvers),
        f"{first} RMS / {last}'s (cost)",
        f"reach < {REACH_M:g} m: " + " / ".join(solvers) + " (max steps)",
    ]
    body = []
    for name, row in rows.items():
        res = row["solvers"]
        cells = [
            f"{r['cost']:.1f} / {r['rms']:.4f} / {r['collisions']} ({r['runs_with_collision']})"
            for r in (res[s] for s in solvers)
        ]
        body.append(
            [
                f"`{name}`" if name != "default" else name,
                seeds_text(row["seeds"]),
                *cells,
                f"{res[first]['rms'] / res[last]['rms']:.3f} ({res[first]['cost'] / res[last]['cost']:.3f})",
                " / ".join(_reach(res[s]) for s in solvers),
            ]
        )
    better = [n for n, row in rows.items() if row["solvers"][first]["rms"] < row["solvers"][last]["rms"]]
    hits = {s: sum(row["solvers"][s]["collisions"] for row in rows.values()) for s in solvers}
    off = sum(row["solvers"][first].get("off_grid", 0) for row in rows.values())
    reading = (
        f"{first}'s RMS error is below {last}'s on {len(better)} of {len(rows)} scenarios"
        + (f" ({', '.join(better)})" if better else "")
        + "; collisions in all: "
        + ", ".join(f"{s} {n}" for s, n in hits.items())
        + f"; steps off {first}'s grid: {off}. 'reach' counts the steps until the position error is first below "
        f"{REACH_M:g} m (the largest over the seeds)."
    )
    return table(head, body), reading


def run_gpi_scenarios(ctx: Context) -> PartOutput:
    """The ``gpi-scenarios`` part: GPI against IPOPT on every scenario the README lists, far starts included.

    Parameters
    ----------
    ctx : Context
        The run's context.

    Returns
    -------
    PartOutput
        The table and its reading.
    """
    solvers = GPI_SCENARIO_SOLVERS
    rows: dict[str, dict[str, Any]] = {}
    cmds = []
    for name, n in GPI_SCENARIOS:
        sc = load_scenario(None if name is None else scenario_file(name))
        if ctx.quick:
            sc = sc.replace(steps=min(sc.steps, QUICK_STEPS))
        seeds = list(range(0, _seed_count(ctx, n)))
        res = scenario_runs(sc, solvers, seeds, ctx.workers)
        rows[name or "default"] = {"seeds": seeds, "steps": sc.steps, "solvers": res}
        flag = "" if name is None else f" --scenario scenarios/{name}"
        cmds.append(
            f"python benchmarks/benchmark_gpi_scenarios.py{flag} --seed 0 --seeds {len(seeds)} "
            f"--solvers {_labels(solvers)}{steps_flag(ctx)}"
        )
    md, reading = gpi_scenarios_table(rows, solvers)
    return PartOutput(blocks=(block(md, reading),), commands=tuple(cmds), data={"scenarios": rows})


# ----------------------------------------------------------------------------- reliability
def run_reliability(ctx: Context) -> PartOutput:
    """The ``reliability`` part: the default scenario at 1x, 2x and 3x its noise, 100 seeds from 0.

    Parameters
    ----------
    ctx : Context
        The run's context.

    Returns
    -------
    PartOutput
        The table and its reading.
    """
    from ..experiments import compare

    seeds = list(range(0, _seed_count(ctx, RELIABILITY_SEEDS, 2)))
    rows: dict[str, dict[str, Any]] = {}
    cmds = []
    for level, name in RELIABILITY_NOISE:
        sc = load_scenario(None if name is None else scenario_file(name))
        if ctx.quick:
            sc = sc.replace(steps=QUICK_STEPS)
        result = compare(sc, list(RELIABILITY_SOLVERS), seeds, workers=ctx.workers)
        rows[level] = {}
        for label, a in result.solvers.items():
            rows[level][label] = {
                **_slim(a),
                "runs_with_collision": int(sum(r.metrics["collisions"] > 0 for r in result.runs[label])),
            }
        flag = "" if name is None else f" --scenario scenarios/{name}"
        cmds.append(
            f"mpc-track compare --solvers {_labels(RELIABILITY_SOLVERS)} --seed 0 --seeds {len(seeds)}{flag}"
            f"{steps_flag(ctx)}"
        )
    body = [
        [
            level,
            label,
            r["runs"],
            f"{r['collisions']} ({r['runs_with_collision']})",
            f"{r['min_clearance']:+.3f}",
            r["failures"],
            f"{r['cost']:.1f} ± {r['cost_std']:.1f}",
        ]
        for level, by in rows.items()
        for label, r in by.items()
    ]
    t = table(
        ["noise", "solver", "runs", "collisions (runs with one)", "worst clearance [m]", "solver failures", "cost"],
        body,
    )
    parts = [
        f"at {level}: " + ", ".join(f"{label} {r['runs_with_collision']}" for label, r in by.items())
        for level, by in rows.items()
    ]
    reading = (
        f"Runs with a collision, of {len(seeds)} per solver and noise level (seeds {seeds_text(seeds)}), "
        + "; ".join(parts)
        + ". The CECs' margins come from the chance constraints (the predicted spread of the error); GPI's policy is "
        "solved for the noise it meets."
    )
    return PartOutput(blocks=(block(t, reading),), commands=tuple(cmds), data={"seeds": seeds, "levels": rows})


# ----------------------------------------------------------------------------- suite and traps
def family_cell(a: Mapping[str, Any]) -> str:
    """A suite aggregate as ``runs with a collision (collisions)[, N stalled]``.

    Parameters
    ----------
    a : mapping
        One aggregate of :func:`mpc.suite.report.aggregates`.

    Returns
    -------
    str
        The cell (``n/a`` when no run applied).
    """
    if not a.get("runs"):
        return "n/a"
    stalls = f", {a['stalled_runs']} stalled" if a["stalled_runs"] else ""
    return f"{a['runs_with_collision']} ({a['collisions']}){stalls}"


def run_suite_part(ctx: Context) -> PartOutput:
    """The ``suite`` part: the leaderboard over the nine families, its table, per-family table and figure.

    Parameters
    ----------
    ctx : Context
        The run's context.

    Returns
    -------
    PartOutput
        Two tables, their readings and the figure.
    """
    from ..suite import report
    from ..suite.runner import DEFAULT_INSTANCES, DEFAULT_SEEDS, run_suite

    instances, seeds = ctx.pick((DEFAULT_INSTANCES, DEFAULT_SEEDS), (1, 1))
    steps = ctx.pick(None, QUICK_STEPS)
    result = run_suite(list(SUITE_SOLVERS), "all", instances, seeds, workers=ctx.workers, steps=steps)
    files = report.write(result, ctx.folder)
    aggs = report.aggregates(result)
    overall = aggs[report.OVERALL]
    head = ["solver", *report.COLUMNS]
    body = [[s, *report_cells(a)] for s, a in overall.items()]
    fewest = leaders({s: a.get("runs_with_collision", np.inf) for s, a in overall.items()})
    cheapest = leaders({s: a.get("cost_ratio", {}).get("median", np.inf) for s, a in overall.items()})
    reading = (
        f"{len(result.families)} families x {instances} instance(s) x {seeds} seed(s) per solver: fewest runs with a "
        f"collision: {fewest}; lowest median cost / best: {cheapest}; "
        + ", ".join(
            f"{s} {a.get('runs_with_collision', 0)} colliding and {a.get('stalled_runs', 0)} stalled runs"
            for s, a in overall.items()
        )
        + "."
    )
    fam_rows = [
        [
            s,
            *(
                f"{family_cell(aggs[f][s])} · {aggs[f][s]['cost_ratio']['median']:.2f} · "
                f"{aggs[f][s]['step_ms']['median']:.2f}"
                if aggs[f][s].get("runs")
                else "n/a"
                for f in result.families
            ),
        ]
        for s in result.solvers
    ]
    fam_table = table(["solver", *result.families], fam_rows)
    flags = f" --instances {instances} --seeds {seeds}{steps_flag(ctx)}" if ctx.quick else ""
    return PartOutput(
        blocks=(
            block(table(head, body), reading, "All families:"),
            block(
                fam_table,
                "",
                "Per family: runs with a collision (collisions), stalls if any · cost / best median · "
                "step median [ms]:",
            ),
        ),
        commands=(f"mpc-track suite --solvers {_labels(SUITE_SOLVERS)}{flags} --workers {ctx.workers} --out suite",),
        data={"instances": instances, "seeds": seeds, "steps": steps, "aggregates": aggs},
        figures=(files["figure"],),
    )


def report_cells(a: Mapping[str, Any]) -> list[str]:
    """The leaderboard's cells of one aggregate (:func:`mpc.suite.report.cells`, in its ``COLUMNS``' order)."""
    from ..suite.report import cells

    return cells(a)


def cost_over(result: Any, solver: str, yardstick: str, families: Sequence[str]) -> float:
    """Mean closed-loop cost of ``solver`` over ``yardstick``'s on the same runs of ``families``.

    Parameters
    ----------
    result : mpc.suite.runner.SuiteResult
        The suite's runs.
    solver, yardstick : str
        Two of its solver labels.
    families : sequence of str
        The families whose runs count (those where both ran).

    Returns
    -------
    float
        The ratio of the means (nan when no run counts).
    """
    cost: dict[tuple[str, int, int, str], float] = {}
    for r in result.runs:
        if r.result is not None and r.family in families:
            cost[r.family, r.instance, r.seed, r.solver] = r.result.metrics["closed_loop_cost"]
    keys = [k[:3] for k in cost if k[3] == solver and (*k[:3], yardstick) in cost]
    if not keys:
        return float("nan")
    return float(np.mean([cost[(*k, solver)] for k in keys]) / np.mean([cost[(*k, yardstick)] for k in keys]))


def family_table(
    result: Any,
    families: Sequence[str],
    yardstick: str | None,
    cost_families: Sequence[str],
    solvers: Sequence[str] | None = None,
) -> tuple[str, dict[str, Any]]:
    """Per solver: each family's cell, stalled runs, mean cost over the yardstick's, pooled step median / p99.

    Parameters
    ----------
    result : mpc.suite.runner.SuiteResult
        The suite's runs.
    families : sequence of str
        The columns.
    yardstick : str or None
        The solver whose mean cost the others are divided by (None: mean cost per family in the cells).
    cost_families : sequence of str
        The families that ratio is taken over.
    solvers : sequence of str, optional
        The rows (default: every solver of the result).

    Returns
    -------
    tuple
        The markdown table and its numbers per solver.
    """
    from ..suite import report

    aggs = report.aggregates(result)
    rows, data = [], {}
    for s in solvers or result.solvers:
        overall = aggs[report.OVERALL][s]
        runs = [r for r in result.runs if r.solver == s and r.result is not None]
        costs = {
            f: float(np.mean([r.result.metrics["closed_loop_cost"] for r in runs if r.family == f]))
            if any(r.family == f for r in runs)
            else float("nan")
            for f in families
        }
        cells = [
            family_cell(aggs[f][s]) + ("" if yardstick else f" · {costs[f]:.1f}" if aggs[f][s].get("runs") else "")
            for f in families
        ]
        rel = cost_over(result, s, yardstick, cost_families) if yardstick else float("nan")
        step = overall.get("step_ms", {"median": float("nan"), "p99": float("nan")})
        rows.append(
            [
                s,
                *cells,
                overall.get("stalled_runs", 0),
                *([f"{rel:.3f}"] if yardstick else []),
                f"{step['median']:.2f} / {step['p99']:.1f}",
            ]
        )
        data[s] = {
            "families": {f: aggs[f][s] for f in families},
            "runs_with_collision": overall.get("runs_with_collision", 0),
            "collisions": overall.get("collisions", 0),
            "stalled_runs": overall.get("stalled_runs", 0),
            "runs": overall.get("runs", 0),
            "mean_cost": costs,
            "cost_over_yardstick": rel,
            "step_ms": step,
        }
    head = [
        "solver",
        *families,
        "stalled runs",
        *([f"cost / {yardstick}'s ({', '.join(cost_families)})"] if yardstick else []),
        "step median / p99 [ms]",
    ]
    return table(head, rows), data


def run_traps(ctx: Context) -> PartOutput:
    """The ``traps`` part: the trap families, 5 instances x 10 seeds, the answers to a disc on the path.

    Parameters
    ----------
    ctx : Context
        The run's context.

    Returns
    -------
    PartOutput
        The table, its reading and the ``traps`` snippet.
    """
    from ..suite.runner import run_suite

    instances, seeds = ctx.pick((TRAP_INSTANCES, TRAP_SEEDS), (1, 1))
    steps = ctx.pick(None, QUICK_STEPS)
    everyone = list(dict.fromkeys([*TRAP_SOLVERS, *TRAP_OPTIONS]))
    result = run_suite(everyone, list_families(TRAP_FAMILIES), instances, seeds, workers=ctx.workers, steps=steps)
    yard = TRAP_YARDSTICK if TRAP_YARDSTICK in result.solvers else result.solvers[0]
    md, data = family_table(result, TRAP_FAMILIES, yard, TRAP_COST_FAMILIES, TRAP_SOLVERS)
    beside = [s for s in TRAP_OPTIONS_BESIDE if s in result.solvers and s not in TRAP_OPTIONS]
    md2, data2 = family_table(
        result, TRAP_FAMILIES, yard, TRAP_COST_FAMILIES, [*beside[:1], *TRAP_OPTIONS, *beside[1:]]
    )
    reading2 = (
        "On the same runs: "
        + "; ".join(
            f"{s}: {d['runs_with_collision']} runs with a collision, {d['stalled_runs']} stalled, "
            f"{d['cost_over_yardstick']:.3f} of {yard}'s cost, step median / p99 {d['step_ms']['median']:.2f} / "
            f"{d['step_ms']['p99']:.1f} ms"
            for s, d in data2.items()
            if s != yard
        )
        + "."
    )
    clean = [s for s, d in data.items() if not d["runs_with_collision"] and not d["stalled_runs"]]
    reading = (
        f"{instances} instance(s) x {seeds} seed(s) per family, {data[yard]['runs']} runs per solver. Runs with a "
        "collision in all: "
        + ", ".join(f"{s} {d['runs_with_collision']}" for s, d in data.items())
        + f"; neither collisions nor stalls: {', '.join(clean) if clean else 'none'}. Mean cost over {yard}'s on the "
        "same runs of the four trap families: "
        + ", ".join(f"{s} {d['cost_over_yardstick']:.3f}" for s, d in data.items() if s != yard)
        + "."
    )
    flags = f" --steps {QUICK_STEPS}" if ctx.quick else ""
    common = (
        f"--families {_labels(TRAP_FAMILIES)} --instances {instances} --seeds {seeds}{flags} --workers {ctx.workers}"
    )
    cmds = (
        f'mpc-track suite --solvers "{_labels(TRAP_SOLVERS)}" {common}',
        f'mpc-track suite --solvers "{_labels([*beside[:1], *TRAP_OPTIONS, *beside[1:]])}" {common}',
    )
    return PartOutput(
        blocks=(
            block(md, reading, "Runs with a collision (collisions), stalls if any, per family; step times pooled:"),
            block(md2, reading2, "An option to know, on the same runs: osqp with the GPI value and two QPs a step:"),
        ),
        commands=cmds,
        data={
            "instances": instances,
            "seeds": seeds,
            "steps": steps,
            "yardstick": yard,
            "solvers": data,
            "options": data2,
        },
        snippets={"traps": md},
    )


def list_families(names: Sequence[str]) -> str:
    """Family names as ``run_suite`` takes them.

    Parameters
    ----------
    names : sequence of str
        Family names.

    Returns
    -------
    str
        Comma-separated.
    """
    return ",".join(names)


# ----------------------------------------------------------------------------- course
#: the (Q, q, R, T) points of the report's tables II-V (T; Q; q; R with q = 30), each run once
COURSE_POINTS = (
    (10, 10, 5, 10),
    (10, 10, 5, 15),
    (10, 10, 5, 25),
    (20, 10, 5, 10),
    (30, 10, 5, 10),
    (10, 30, 5, 10),
    (10, 80, 5, 10),
    (10, 30, 15, 10),
)


def run_course(ctx: Context) -> PartOutput:
    """The ``course`` part: the course report's IPOPT table (docs/problem.md; effect of T, Q, q, R), beside its numbers.

    Parameters
    ----------
    ctx : Context
        The run's context.

    Returns
    -------
    PartOutput
        The table and its reading.
    """
    from ..experiments import RunSettings, Variant, execute, solver_spec

    base = default_scenario(ctx)
    spec = solver_spec(COURSE_SOLVER)
    variants = [
        Variant(
            f"Q={Q},q={q},R={R},T={T}",
            spec.solver,
            base.replace(cost={"Q": Q, "q": q, "R": R, "horizon": T}),
            spec.options,
        )
        for Q, q, R, T in COURSE_POINTS
    ]
    seed = base.noise.seed
    runs = execute(variants, [seed], RunSettings())  # one process: the step times compare
    rows = {}
    for (Q, q, R, T), v in zip(COURSE_POINTS, variants, strict=True):
        s = runs[v.label][0].summary()
        rep = COURSE_REPORT.get((Q, q, R, T))
        rows[v.label] = {
            "Q": Q,
            "q": q,
            "R": R,
            "T": T,
            "final_error": s["final_error"],
            "mean_step_ms": s["step_time_ms"]["mean"],
            "failures": s["solver_failures"],
            "report_final_error": None if rep is None else rep[1],
            "report_step_ms": None if rep is None else rep[0],
            "report_failed": (Q, q, R, T) in COURSE_FAILED,
        }

    def rep_err(r: Mapping[str, Any]) -> str:  # the report's final error, or that its IPOPT failed
        if r["report_failed"]:
            return "IPOPT failed"
        return "" if r["report_final_error"] is None else f"{r['report_final_error']:.2f}"

    body = [
        [
            r["Q"],
            r["q"],
            r["R"],
            r["T"],
            rep_err(r),
            f"{r['final_error']:.2f}" + (f", {r['failures']} failures" if r["failures"] else ""),
            "-" if r["report_step_ms"] is None else f"{r['report_step_ms']:.2f}",
            f"{r['mean_step_ms']:.2f}",
        ]
        for r in rows.values()
    ]
    t = table(["Q", "q", "R", "T", "report: final error", "ours", "report: avg step [ms]", "ours"], body)
    mine = [r["final_error"] for r in rows.values()]
    theirs = [r["report_final_error"] for r in rows.values() if r["report_final_error"] is not None]
    steps_ours = [r["mean_step_ms"] for r in rows.values()]
    steps_theirs = [r["report_step_ms"] for r in rows.values() if r["report_step_ms"] is not None]
    reading = (
        f"{COURSE_SOLVER} on seed {seed}, {base.steps} steps: our final errors span {min(mine):.2f}-{max(mine):.2f} "
        f"against the report's {min(theirs):.2f}-{max(theirs):.2f}; our mean step {min(steps_ours):.2f}-"
        f"{max(steps_ours):.2f} ms against its {min(steps_theirs):.2f}-{max(steps_theirs):.2f} ms (it rebuilt a CasADi "
        f"Opti problem every step; we build once and warm-start). Failed steps in all: "
        f"{sum(r['failures'] for r in rows.values())}"
        + ("" if not ctx.quick else "; a quick run's final errors sum fewer steps than the report's")
        + "."
    )
    return PartOutput(
        blocks=(block(t, reading),),
        commands=(
            f"python examples/04_report_tables.py --seeds 1{steps_flag(ctx)}",
            f"mpc-track sweep --solver {COURSE_SOLVER} --grid Q=10,20,30 --grid horizon=10,15,25 --seeds 1 "
            f"--workers 1{steps_flag(ctx)}",
        ),
        data={"seed": seed, "steps": base.steps, "rows": rows},
    )


# ----------------------------------------------------------------------------- chance
def chance_overhead(solver: str, scenario: Scenario, seeds: Sequence[int]) -> dict[str, Any]:
    """Median step of ``solver`` with its chance constraints (the default) over without, seed by seed.

    Both controllers run on the same seed one after the other (off, on, then the next seed), so they
    see the same machine load.

    Parameters
    ----------
    solver : str
        A registered CEC.
    scenario : Scenario
        The scenario.
    seeds : sequence of int
        The noise seeds.

    Returns
    -------
    dict
        ``off`` and ``on`` (median step per seed, ms), ``ratios`` (on / off per seed), ``ratio`` (their median),
        ``cost_off``, ``cost_on`` (mean closed-loop cost).
    """
    from ..registry import make_controller
    from ..simulate import simulate

    off = make_controller(solver, scenario, risk=None)
    on = make_controller(solver, scenario)
    m_off, m_on, c_off, c_on = [], [], [], []
    for seed in seeds:
        a, b = simulate(scenario, off, seed=seed), simulate(scenario, on, seed=seed)
        m_off.append(float(np.median(a.step_ms)))
        m_on.append(float(np.median(b.step_ms)))
        c_off.append(a.metrics["closed_loop_cost"])
        c_on.append(b.metrics["closed_loop_cost"])
    ratios = [b / a for a, b in zip(m_off, m_on, strict=True)]
    return {
        "seeds": list(seeds),
        "off": m_off,
        "on": m_on,
        "ratios": ratios,
        "ratio": float(np.median(ratios)),
        "cost_off": float(np.mean(c_off)),
        "cost_on": float(np.mean(c_on)),
    }


def chance_table(rows: Mapping[str, Mapping[str, Any]]) -> tuple[str, str]:
    """The chance constraints' step-time table and its reading.

    Parameters
    ----------
    rows : mapping
        Per solver, :func:`chance_overhead`'s result.

    Returns
    -------
    tuple of str
        The markdown table and its reading.
    """
    md = table(
        [
            "solver",
            "seeds",
            "median step off / on (ms, median over seeds)",
            "on / off (median; min-max)",
            "cost off / on",
        ],
        [
            [
                s,
                seeds_text(r["seeds"]),
                f"{np.median(r['off']):.3f} / {np.median(r['on']):.3f}",
                f"{r['ratio']:.3f} ({min(r['ratios']):.3f}-{max(r['ratios']):.3f})",
                f"{r['cost_off']:.1f} / {r['cost_on']:.1f} ({pct(r['cost_on'], r['cost_off'])})",
            ]
            for s, r in rows.items()
        ],
    )
    reading = (
        "The chance constraints (on by default, risk 0.005) against the fixed margin alone (risk=none), each seed "
        "run with both in turn: median step "
        + ", ".join(f"{s} {pct(r['ratio'], 1.0)}" for s, r in rows.items())
        + "; mean cost "
        + ", ".join(f"{s} {pct(r['cost_on'], r['cost_off'])}" for s, r in rows.items())
        + "."
    )
    return md, reading


def run_chance(ctx: Context) -> PartOutput:
    """The ``chance`` part: the chance constraints' step-time overhead, and their effect family by family.

    Parameters
    ----------
    ctx : Context
        The run's context.

    Returns
    -------
    PartOutput
        Two tables and their readings.
    """
    from ..suite.runner import run_suite

    sc = default_scenario(ctx)
    first, n = CHANCE_SEEDS[0], _seed_count(ctx, CHANCE_SEEDS[1], 2)
    seeds = list(range(first, first + n))
    rows = {s: chance_overhead(s, sc, seeds) for s in CHANCE_SOLVERS}
    t1, r1 = chance_table(rows)
    instances, fseeds = ctx.pick((CHANCE_FAMILY_INSTANCES, CHANCE_FAMILY_SEEDS), (1, 1))
    steps = ctx.pick(None, QUICK_STEPS)
    suite = run_suite(list(CHANCE_FAMILY_SOLVERS), "all", instances, fseeds, workers=ctx.workers, steps=steps)
    t2, data2 = family_table(suite, suite.families, None, ())
    r2 = (
        "Runs with a collision in all: "
        + ", ".join(f"{s} {d['runs_with_collision']} ({d['collisions']})" for s, d in data2.items())
        + "; stalled runs: "
        + ", ".join(f"{s} {d['stalled_runs']}" for s, d in data2.items())
        + "."
    )
    sf = steps_flag(ctx)
    return PartOutput(
        blocks=(
            block(t1, r1, "Step-time overhead, default scenario:"),
            block(t2, r2, "Family by family: runs with a collision (collisions), stalls if any · mean cost:"),
        ),
        commands=(
            f"python benchmarks/benchmark_chance.py --solvers {_labels(CHANCE_SOLVERS)} --first-seed {first} "
            f"--seeds {n}{sf}",
            f'mpc-track suite --solvers "{_labels(CHANCE_FAMILY_SOLVERS)}" --families all --instances {instances} '
            f"--seeds {fseeds}{sf} --workers {ctx.workers}",
        ),
        data={"overhead": rows, "families": data2},
    )


# ----------------------------------------------------------------------------- margins
def run_margins(ctx: Context) -> PartOutput:
    """The ``margins`` part: the default safety margin against clearance and cost at 1x-3x the noise.

    Parameters
    ----------
    ctx : Context
        The run's context.

    Returns
    -------
    PartOutput
        The table and its reading.
    """
    from ..experiments import RunSettings, Variant, execute, solver_spec

    base = default_scenario(ctx)
    spec = solver_spec(MARGIN_SOLVER)
    cells = ctx.pick(MARGIN_CELLS, ((1, 0.15), (2, 0.15)))
    seeds = list(range(0, _seed_count(ctx, MARGIN_SEEDS)))
    variants = [
        Variant(
            f"{scale}x/{margin:.2f}",
            spec.solver,
            base.replace(safety_margin=margin, noise={"std": tuple(scale * s for s in base.noise.std)}),
            spec.options,
        )
        for scale, margin in cells
    ]
    runs = execute(variants, seeds, RunSettings(), workers=ctx.workers)
    rows = {}
    for (scale, margin), v in zip(cells, variants, strict=True):
        ms = [r.metrics for r in runs[v.label]]
        hits = [m["collisions"] for m in ms]
        rows[v.label] = {
            "noise": scale,
            "margin": margin,
            "collisions": int(sum(hits)),
            "runs_with_collision": int(sum(h > 0 for h in hits)),
            "worst_clearance": float(min(m["min_clearance"] for m in ms)),
            "mean_cost": float(np.mean([m["closed_loop_cost"] for m in ms])),
            "mean_rms": float(np.mean([m["rms_position_error"] for m in ms])),
        }
    body = [
        [
            f"{r['noise']}x",
            f"{r['margin']:.2f}",
            r["collisions"],
            r["runs_with_collision"],
            f"{r['worst_clearance']:+.3f}",
            f"{r['mean_cost']:.1f}",
            f"{r['mean_rms']:.4f}",
        ]
        for r in rows.values()
    ]
    t = table(
        ["noise", "margin", "collisions", "runs with a collision", "worst clearance (m)", "mean cost", "mean RMS (m)"],
        body,
    )
    nominal = [r for r in rows.values() if r["noise"] == 1]
    safe = [r["margin"] for r in nominal if r["collisions"] == 0]
    reading = f"{MARGIN_SOLVER}, seeds {seeds_text(seeds)} in every cell. "
    if safe:
        reading += f"At the nominal noise the smallest margin with no collision is {min(safe):.2f} m"
    else:
        reading += "Every cell at the nominal noise had a collision"
    if len(nominal) > 1:
        lo, hi = nominal[0], nominal[-1]
        move = pct(hi["mean_cost"], lo["mean_cost"])
        reading += f"; from {lo['margin']:.2f} to {hi['margin']:.2f} m the mean cost moves {move}"
    worst = {scale: min(r["worst_clearance"] for r in rows.values() if r["noise"] == scale) for scale, _ in cells}
    reading += "; worst clearance per noise level: " + ", ".join(f"{k}x {v:+.3f} m" for k, v in worst.items()) + "."
    by_margins: dict[str, list[str]] = {}  # the example runs every margin at every noise level: group the cells
    for scale in dict.fromkeys(sc for sc, _ in cells):
        key = ",".join(f"{m:g}" for s_, m in cells if s_ == scale)
        by_margins.setdefault(key, []).append(f"{scale:g}")
    solver = spec.solver
    cmds = tuple(
        f"python examples/07_margins_and_risk.py --solver {solver} --risks none --margins {m} --noise {','.join(n)} "
        f"--seeds {len(seeds)} --seed0 0{steps_flag(ctx)}"
        for m, n in by_margins.items()
    )
    return PartOutput(
        blocks=(block(t, reading),),
        commands=cmds,
        data={"solver": MARGIN_SOLVER, "seeds": seeds, "cells": rows},
    )


# ----------------------------------------------------------------------------- the short README table
def which_controller(outputs: Mapping[str, PartOutput]) -> str:
    """The README's "which controller" table: the default scenario (``compare``) and the trap families (``traps``).

    Parameters
    ----------
    outputs : mapping
        The ``compare`` and ``traps`` outputs.

    Returns
    -------
    str
        A markdown table and a line of reading.
    """
    cmp = outputs["compare"].data["solvers"]
    traps = outputs["traps"].data["solvers"]
    yard_c = "ipopt" if "ipopt" in cmp else next(iter(cmp))
    yard_t = outputs["traps"].data["yardstick"]
    labels = list(dict.fromkeys([*cmp, *traps]))
    rows = []
    for s in labels:
        c, t = cmp.get(s), traps.get(s)
        rows.append(
            [
                s,
                "" if c is None else ("(yardstick)" if s == yard_c else pct(c["cost"], cmp[yard_c]["cost"])),
                "" if c is None else f"{c['step_median_ms']:.3f}",
                "" if c is None else c["collisions"],
                "" if t is None else f"{t['runs_with_collision']} of {t['runs']}",
                "" if t is None else t["stalled_runs"],
                "" if t is None else ("(yardstick)" if s == yard_t else f"{t['cost_over_yardstick']:.2f}x"),
            ]
        )
    head = [
        "controller",
        f"default scenario: cost vs {yard_c}",
        "step median [ms]",
        "collisions",
        "trap families: runs with a collision",
        "stalled runs",
        f"cost / {yard_t}'s",
    ]
    fastest = leaders({s: (cmp[s]["step_median_ms"] if s != "baseline" else np.inf) for s in cmp})
    safest = leaders({s: traps[s]["runs_with_collision"] for s in traps})
    return (
        table(head, rows)
        + f"\n\nFastest MPC step on the default scenario: {fastest}; fewest runs with a collision on the trap "
        f"families: {safest} ({min(t['runs_with_collision'] for t in traps.values())} of "
        f"{max(t['runs'] for t in traps.values())})."
    )


# ----------------------------------------------------------------------------- registration, in page order
CORE_PARTS = (
    Part(
        "compare",
        "The solvers side by side (default scenario)",
        run_compare,
        "compare, 20 seeds, four figures",
        ("compare",),
    ),
    Part("oracle", "The yardstick: the whole-run optimum", run_oracle, "the oracle and noise-free cost / oracle"),
    Part("horizon", "Step time against horizon", run_horizon, "T = 5..80, the fatrop and plain-RTI references"),
    Part("tails", "The worst step, per suite family", run_tails, "median / p99 / max step per family"),
    Part("deadline", "Deadline mode", run_deadline, "osqp at 1 ms, fatrop and ipopt at 3 ms, ipopt at 8 ms on traps"),
    Part("gpi-scenarios", "GPI on every scenario, far starts", run_gpi_scenarios, "gpi against ipopt per scenario"),
    Part("reliability", "Reliability: 1x, 2x and 3x the noise", run_reliability, "100 seeds per noise level"),
    Part("margins", "The default safety margin", run_margins, "fatrop with the fixed margin, 0-0.25 m"),
    Part("suite", "The scenario suite (leaderboard)", run_suite_part, "nine families, the leaderboard"),
    Part("traps", "The trap families on more runs", run_traps, "five families x 5 instances x 10 seeds", ("traps",)),
    Part("chance", "The chance constraints: step time and families", run_chance, "overhead and family table"),
    Part(
        "course",
        "The course's tables (docs/problem.md), reproduced",
        run_course,
        "ipopt over the report's (Q, q, R, T)",
    ),
)

for _part in CORE_PARTS:
    register_part(_part)
register_snippet(Snippet("which-controller", ("compare", "traps"), which_controller))
