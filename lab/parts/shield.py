"""The ``shield`` part: the safety shield (``shield=dp``) on every controller, paired run by run with its
unshielded self, on the trap families and every family; the default scenario at 2x and 3x its noise against
GPI; the filter's own time per step; F's solve against the policy's; F's calibration against Monte Carlo
(figure) and a risk map.  The studies are :mod:`lab.studies.shield`."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from mpc.scenario import Scenario

from ..results.core import Context, Data, Part, PartOutput, block, seeds_text, table
from ..studies.shield import (
    UNSHIELDED,
    Case,
    calibration,
    calibration_figure,
    calibration_states,
    decide_overhead,
    paired_runs,
    solve_costs_alone,
    solve_costs_side_by_side,
    suite_records,
    summarize,
)
from .common import QUICK_STEPS, TRAP_FAMILIES, TRAP_INSTANCES, TRAP_SEEDS, bundled, labels, scenario_flag

#: the controllers the part shields, each beside its unshielded self (a guided one too: the shield wraps any)
SOLVERS = ("osqp", "ipopt", "baseline", "osqp-gpi")
ALL_INSTANCES, ALL_SEEDS = 5, 4
#: the default scenario at 2x and 3x its noise, 100 seeds from 0: the CECs shielded against GPI
NOISE_LEVELS = (("2x", "noise_2x.toml"), ("3x", "noise_3x.toml"))
NOISE_SOLVERS, NOISE_SEEDS = ("osqp", "ipopt"), 100
OVERHEAD_SEEDS = (10, 5)  # first seed, count: one process, side by side
CALIBRATION_STEPS = (11, 54)  # the reference passes the disc at (1, 2), then runs into the one at (-2, -2)
CALIBRATION_RUNS, CALIBRATION_STATES = 10_000, 6
QUICK_FAMILIES = ("waypoints",)  # a finite horizon: its F is one backward sweep
PAIR_HEAD = [
    "controller",
    "runs",
    "runs with a collision",
    "stalled",
    "interventions / run",
    "cost vs unshielded, mean / largest (runs it did not collide on)",
    "runs never shielded (their runs)",
]


def _pairs(solvers: Sequence[str]) -> list[str]:
    return [x for s in solvers for x in (s, f"{s}[shield=dp]")]


# ----------------------------------------------------------------------------- compute
def _suites(ctx: Context, steps: int | None) -> dict[str, Any]:
    """The shielded and unshielded controllers on the trap families and on every family."""
    from mpc.suite.runner import run_suite

    suites = ctx.pick(
        (("traps", labels(TRAP_FAMILIES), TRAP_INSTANCES, TRAP_SEEDS), ("families", "all", ALL_INSTANCES, ALL_SEEDS)),
        (("traps", labels(QUICK_FAMILIES), 1, 1),),
    )
    out = {}
    for name, fams, instances, seeds in suites:
        result = run_suite(_pairs(SOLVERS), fams, instances, seeds, workers=ctx.workers, steps=steps)
        out[name] = {
            "families": fams,
            "instances": instances,
            "seeds": seeds,
            "summary": summarize(suite_records(result)),
        }
    return out


def _noise(ctx: Context, steps: int | None) -> dict[str, Any]:
    """The default scenario at 2x and 3x its noise: the CECs shielded and not, and GPI, on the same seeds."""
    nseeds = ctx.pick(NOISE_SEEDS, 2)
    noise = {}
    for level, file in NOISE_LEVELS[: ctx.pick(len(NOISE_LEVELS), 1)]:
        case = Case(level, bundled(file), tuple(range(nseeds)))
        recs = paired_runs([case], [*NOISE_SOLVERS, "gpi"], [{}], ctx.workers, steps)
        noise[level] = [r for r in summarize(recs) if r["solver"] != "gpi" or r["setting"] == UNSHIELDED]
    return {"noise": noise, "noise_seeds": nseeds, "noise_scenarios": dict(NOISE_LEVELS)}


def _overhead(ctx: Context, steps: int | None) -> dict[str, Any]:
    """Each controller's median step with and without the shield side by side, and the filter alone."""
    from mpc import make_controller, simulate

    first, count = OVERHEAD_SEEDS
    oseeds = list(range(first, first + ctx.pick(count, 1)))
    sc = Scenario.default() if steps is None else Scenario.default().replace(steps=steps)
    over = {}
    for s in SOLVERS:
        med = {}
        for label, opts in ((s, {}), (f"{s}[shield=dp]", {"shield": "dp"})):
            c = make_controller(s, sc, **opts)
            med[label] = float(np.median(np.concatenate([simulate(sc, c, seed=x).step_ms for x in oseeds])))
        over[s] = {"step_median_ms": med, "filter": decide_overhead(sc, oseeds, s)}
    return {"overhead": over, "overhead_seeds": oseeds}


def _calibration_and_map(ctx: Context, risk: Any, sc0: Scenario) -> dict[str, Any]:
    """F* against Monte Carlo at states chosen by F* alone (figure), and F* over the workspace (risk map)."""
    from mpc.controllers.shield import DEFAULT_HORIZON
    from mpc.plots import plot_risk_map

    cal = []
    runs = ctx.pick(CALIBRATION_RUNS, 200)
    for k in CALIBRATION_STEPS[: ctx.pick(2, 1)]:
        states = calibration_states(risk, k, count=ctx.pick(CALIBRATION_STATES, 2))
        cal += [{**r, "step": k} for r in calibration(risk, k, states, runs, seed=k)]
    calibration_figure(cal, ctx.folder / "calibration.png")
    k = CALIBRATION_STEPS[-1]
    xmin, xmax, ymin, ymax = sc0.limits.workspace
    res = ctx.pick(0.05, 0.2)
    xs, ys = np.arange(xmin, xmax + 1e-9, res), np.arange(ymin, ymax + 1e-9, res)
    P = np.stack(np.meshgrid(xs, ys, indexing="ij"), axis=-1).reshape(-1, 2)
    _, F = risk.safest(k, np.column_stack([P, np.full(len(P), sc0.reference_at(k)[2])]))
    F = F.reshape(len(xs), len(ys))
    F[sc0.clearance(P).reshape(F.shape) < 0] = 1.0
    title = f"default scenario: F* within H = {DEFAULT_HORIZON} steps at step {k}"
    plot_risk_map(sc0, xs, ys, F, k, ctx.folder / "risk_map.png", title)
    return {"calibration": cal, "calibration_runs": runs, "risk_map_step": k}


def compute(ctx: Context) -> dict[str, Any]:
    """The suites, the noise levels, the overhead, F's solve, the calibration and the risk map.

    Parameters
    ----------
    ctx : Context
        The run's context.

    Returns
    -------
    dict
        ``solvers``, ``horizon``, ``grid``; ``traps`` and ``families`` (each: families, instances, seeds and
        :func:`~lab.studies.shield.summarize`'s rows), ``noise`` (per level), ``noise_seeds``,
        ``noise_scenarios``, ``overhead`` (per controller), ``overhead_seeds``, ``solve`` (F's and the policy's
        time and memory), ``calibration`` (per state), ``calibration_runs``, ``risk_map_step``.
    """
    from mpc.controllers.shield import DEFAULT_HORIZON

    from dp.safety import risk_model

    ctx.folder.mkdir(parents=True, exist_ok=True)
    steps = ctx.pick(None, QUICK_STEPS)
    data: dict[str, Any] = {"solvers": list(SOLVERS), "horizon": DEFAULT_HORIZON, "grid": ctx.pick("default", "small")}
    data.update(_suites(ctx, steps))
    data.update(_noise(ctx, steps))
    data.update(_overhead(ctx, steps))
    sc0 = Scenario.default()
    risk = risk_model(sc0, "results", horizon=DEFAULT_HORIZON)
    data["solve"] = (
        solve_costs_side_by_side(sc0, "small", DEFAULT_HORIZON)
        if ctx.quick
        else solve_costs_alone(None, DEFAULT_HORIZON)
    )
    data.update(_calibration_and_map(ctx, risk, sc0))
    return data


# ----------------------------------------------------------------------------- render
def _increase(r: Mapping[str, Any]) -> str:
    if not np.isfinite(r["cost_increase_mean"]):
        return "n/a (every unshielded run collided)"
    return f"{100 * r['cost_increase_mean']:+.2f} % / {100 * r['cost_increase_max']:+.1f} %"


def _pair_rows(summary: Sequence[Mapping[str, Any]]) -> list[list[Any]]:
    rows = []
    for r in summary:
        shielded = r["setting"] != UNSHIELDED
        rows.append(
            [
                r["solver"] if not shielded else r["setting"],
                r["runs"],
                r["runs_with_collision"],
                r["stalled"],
                f"{r['interventions_per_run']:.1f}" if shielded else "",
                _increase(r) if shielded else "",
                f"{r['untouched']} ({'unchanged' if r['untouched_same_run'] else 'CHANGED'})" if shielded else "",
            ]
        )
    return rows


def _pair_reading(summary: Sequence[Mapping[str, Any]]) -> str:
    by = {(r["solver"], r["setting"] != UNSHIELDED): r for r in summary}
    parts = []
    for (solver, shielded), r in by.items():
        if not shielded:
            continue
        plain = by.get((solver, False))
        was = f"{plain['runs_with_collision']} -> " if plain else ""
        parts.append(
            f"{solver}: runs with a collision {was}{r['runs_with_collision']}, stalled "
            f"{plain['stalled'] if plain else '?'} -> {r['stalled']}, cost {_increase(r).split(' / ')[0]} on average "
            f"({r['interventions_per_run']:.1f} interventions a run)"
        )
    return "; ".join(parts) + "."


def _suite_blocks(data: Data) -> list[str]:
    blocks = []
    for name in ("traps", "families"):
        if name not in data:
            continue
        d = data[name]
        title = "the trap families" if name == "traps" else "every family"
        caption = (
            f"The shield on {title} ({d['families']}), {d['instances']} instance(s) x {d['seeds']} seed(s), "
            "paired run by run:"
        )
        blocks.append(block(table(PAIR_HEAD, _pair_rows(d["summary"])), _pair_reading(d["summary"]), caption))
    return blocks


def _label(r: Mapping[str, Any]) -> str:
    return r["setting"] if r["setting"] != UNSHIELDED else r["solver"]


def _noise_block(data: Data) -> str:
    noise = data["noise"]
    rows = [[lv, _label(r), r["runs"], r["runs_with_collision"], r["stalled"]] for lv, s in noise.items() for r in s]
    gpi = {lv: next(r["runs_with_collision"] for r in s if r["solver"] == "gpi") for lv, s in noise.items()}
    reading = (
        "Runs with a collision at "
        + "; ".join(
            f"{lv}: " + ", ".join(f"{_label(r)} {r['runs_with_collision']}" for r in s) + f" (gpi {gpi[lv]})"
            for lv, s in noise.items()
        )
        + f", of {data['noise_seeds']} seeds (from 0) each."
    )
    return block(
        table(["noise", "controller", "runs", "runs with a collision", "stalled"], rows),
        reading,
        "The default scenario at 2x and 3x its noise:",
    )


def _overhead_block(data: Data) -> str:
    over = data["overhead"]
    rows = []
    for s, v in over.items():
        med, alone = v["step_median_ms"], v["filter"]
        shielded = med[f"{s}[shield=dp]"]
        rows.append(
            [
                s,
                f"{med[s]:.3f}",
                f"{shielded:.3f}",
                f"{shielded - med[s]:+.3f}",
                f"{alone['median_us'] / 1e3:.3f}",
                f"{alone['p90_us'] / 1e3:.3f}",
                f"{alone['intervened_median_us'] / 1e3:.3f}",
            ]
        )
    worst = max(v["filter"]["median_us"] for v in over.values()) / 1e3
    head = ["controller", "step median [ms]", "shielded [ms]", "difference", "filter alone, median [ms]", "p90"]
    return block(
        table([*head, "median where it intervened"], rows),
        f"The filter alone takes a median {worst:.3f} ms a step at most (timed at every step of the shielded "
        f"runs, seeds {seeds_text(data['overhead_seeds'])}, one process); the step medians side by side include the "
        "runs' own differences (the shield changes the runs where it intervenes).",
        "Overhead per step (default scenario, one process, side by side):",
    )


def _solve_block(data: Data, ctx: Context) -> str:
    pol, rsk, fin = (data["solve"].get(k) for k in ("policy", "risk", "finite"))
    H = data["horizon"]
    rows = []
    if pol and rsk:
        rows = [
            ["policy (V and its greedy controls)", f"{pol['total_s']:.2f} s", f"{pol['peak_mb'] or 0:.0f} MiB"],
            [
                f"F, H = {H} (discounted fixed point)",
                f"{rsk['total_s']:.2f} s ({rsk['total_s'] / pol['total_s']:.2f}x)",
                f"{rsk['peak_mb'] or 0:.0f} MiB ({(rsk['peak_mb'] or 0) / (pol['peak_mb'] or 1):.2f}x)",
            ],
        ]
        if fin:
            rows.append(
                [
                    f"the H-step recursion, H = {H} (not used)",
                    f"{fin['solve_s']:.2f} s ({fin['solve_s'] / pol['total_s']:.1f}x)",
                    f"{fin['peak_mb']:.0f} MiB",
                ]
            )
    where = "the small grid, in this process (quick run)" if ctx.quick else "each in a fresh process, build and solve"
    return block(
        table([f"default scenario, {data['grid']} grid", "time", "peak memory"], rows),
        f"F against the policy ({where}).",
        "The failure probability's solve:",
    )


def _calibration_block(data: Data) -> str:
    cal = data["calibration"]
    inside = [r for r in cal if r["lo"] <= r["F"] <= r["hi"]]
    above = [r for r in cal if r["F"] > r["hi"]]
    ratio = [r["F"] / r["observed"] for r in cal if r["observed"] > 0]
    rows = [
        [
            r["step"],
            f"{r['F']:.4f}",
            f"{r['observed']:.4f}",
            f"[{r['lo']:.4f}, {r['hi']:.4f}]",
            f"{r['F'] / r['observed']:.2f}" if r["observed"] else "inf",
        ]
        for r in cal
    ]
    return block(
        table(["step", "F*", "observed", "3-sigma interval", "F* / observed"], rows),
        f"{len(inside)} of {len(cal)} states within the Monte Carlo interval, {len(above)} above it "
        + (f"(F* / observed {min(ratio):.2f}-{max(ratio):.2f})" if ratio else "")
        + f"; {data['calibration_runs']:,} runs of the safest policy from each (geometric lengths, mean H = "
        f"{data['horizon']}).",
        "Calibration on the default grid (figure: calibration.png):",
    )


def render(data: Data, ctx: Context) -> PartOutput:
    """The tables and their readings, and the two figures.

    Parameters
    ----------
    data : mapping
        :func:`compute`'s numbers.
    ctx : Context
        The run's context.

    Returns
    -------
    PartOutput
        The section.
    """
    sflag = f" --steps {QUICK_STEPS}" if ctx.quick else ""
    pairs = _pairs(data["solvers"])
    cmds = [
        f'mpc-track suite --solvers "{labels(pairs)}" --families {data[name]["families"]} '
        f"--instances {data[name]['instances']} --seeds {data[name]['seeds']}{sflag} --workers {ctx.workers}"
        for name in ("traps", "families")
        if name in data
    ]
    noisy = labels(_pairs(NOISE_SOLVERS))
    cmds += [
        f'mpc-track compare --solvers "{noisy},gpi"{scenario_flag(data["noise_scenarios"][level])} --seed 0 '
        f"--seeds {data['noise_seeds']}{sflag} --workers {ctx.workers}"
        for level in data["noise"]
    ]
    cmds += [
        f"python -m lab.benchmarks.shield solve --horizon {data['horizon']}",
        f"mpc-track gpi risk --step {data['risk_map_step']} --out risk_map.png",
    ]
    suites, noise, over = _suite_blocks(data), _noise_block(data), _overhead_block(data)
    solve, cal = _solve_block(data, ctx), _calibration_block(data)
    last = lambda b: b.rsplit("\n\n", 1)[-1]  # noqa: E731 - a block's reading: its last paragraph
    return PartOutput(
        blocks=(*suites, noise, over, solve, cal),
        commands=tuple(cmds),
        figures=(ctx.folder / "calibration.png", ctx.folder / "risk_map.png"),
        snippets={
            **({"shield-traps": last(suites[0])} if "traps" in data else {}),
            "shield-noise": last(noise),
            "shield-overhead": last(over),
            "shield-solve": solve.split("\n\n")[1],  # the table: the policy's solve and F's, time and memory
            "shield-calibration": last(cal),
        },
    )


PART = Part(
    "shield",
    "The safety shield: the failure probability on the GPI grid, and a least-restrictive filter",
    compute,
    render,
    "every controller shielded: collisions, cost, overhead, F's solve and its calibration",
    ("shield-traps", "shield-noise", "shield-overhead", "shield-solve", "shield-calibration"),
)
