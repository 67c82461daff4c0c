"""The ``deadline`` part: does every step return within its deadline plus the stated overhead? On the default
scenario (osqp at 1 ms, fatrop and ipopt at 3 ms, osqp without one) and on the trap families (ipopt at 8 ms)."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from mpc.controllers.budget import Cut
from mpc.scenario import Scenario

from ..results.core import Context, Data, Part, PartOutput, block, seeds_text, table
from .common import (
    QUICK_STEPS,
    TRAP_FAMILIES,
    TRAP_INSTANCES,
    TRAP_SEEDS,
    default_scenario,
    family_data,
    family_markdown,
    labels,
    seed_count,
    steps_flag,
)

#: (solver, --max-step-ms): None runs without a deadline and counts the steps over FREE_LIMIT_MS
DEADLINES: tuple[tuple[str, float | None], ...] = (("osqp", None), ("osqp", 1.0), ("fatrop", 3.0), ("ipopt", 3.0))
SEEDS = (10, 20)  # first seed, count
FREE_LIMIT_MS = 5.0
#: a deadline on the trap families (5 instances x 10 seeds, one process): solver, --max-step-ms
SUITE: tuple[str, float] = ("ipopt", 8.0)


def deadline_row(solver: str, max_step_ms: float | None, seeds: Sequence[int], scenario: Scenario) -> dict[str, Any]:
    """One solver under a deadline: a fresh controller per seed, every step's wall time pooled.

    Parameters
    ----------
    solver : str
        A registered name.
    max_step_ms : float or None
        The deadline (None: none, and the steps over :data:`FREE_LIMIT_MS` are counted).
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
    from mpc.controllers.budget import DEADLINE_OVERHEAD_MS
    from mpc.registry import make_controller
    from mpc.simulate import simulate

    limit = FREE_LIMIT_MS if max_step_ms is None else max_step_ms + DEADLINE_OVERHEAD_MS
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
    head = ["solver", "--max-step-ms", "steps", "median / p99 / max [ms]", "steps over", "cut", "collisions"]
    return table([*head, "mean cost"], body)


def compute(ctx: Context) -> dict[str, Any]:
    """Each deadline row on the default scenario's seeds, then the trap families under :data:`SUITE`'s deadline,
    all in one process (a deadline's outcome depends on the load).

    Parameters
    ----------
    ctx : Context
        The run's context.

    Returns
    -------
    dict
        ``seeds`` (first, count), ``overhead_ms``, ``rows`` (:func:`deadline_row` each) and ``trap_families``
        (the solver, its deadline, instances, seeds, steps run and cut, and
        :func:`~lab.parts.common.family_data`'s numbers: ``families`` holds each family's aggregate).
    """
    from mpc.controllers.budget import DEADLINE_OVERHEAD_MS
    from mpc.suite.runner import run_suite

    sc = default_scenario(ctx)
    first, n = SEEDS[0], seed_count(ctx, SEEDS[1])
    rows = [deadline_row(s, d, range(first, first + n), sc) for s, d in DEADLINES]
    solver, limit = SUITE
    instances, fseeds = ctx.pick((TRAP_INSTANCES, TRAP_SEEDS), (1, 1))
    suite = run_suite(
        [solver], labels(TRAP_FAMILIES), instances, fseeds, steps=ctx.pick(None, QUICK_STEPS), max_step_ms=limit
    )
    cut = sum(sum(c is Cut.DEADLINE for c in r.result.cut_by) for r in suite.runs if r.result is not None)
    steps_all = sum(r.result.steps for r in suite.runs if r.result is not None)
    fam = family_data(suite, TRAP_FAMILIES, None, ())[solver]
    return {
        "seeds": [first, n],
        "overhead_ms": DEADLINE_OVERHEAD_MS,
        "rows": rows,
        "trap_families": {
            "solver": solver,
            "max_step_ms": limit,
            "instances": instances,
            "seeds": fseeds,
            "cut": cut,
            "steps": steps_all,
            **fam,
        },
    }


def _limit(ms: float | None) -> str:
    return "none" if ms is None else f"{ms:g}"


def render(data: Data, ctx: Context) -> PartOutput:
    """The two tables and their readings.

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
    rows, t = data["rows"], data["trap_families"]
    first, n = data["seeds"]
    seeds = range(first, first + n)
    parts = []
    for r in rows:
        d = "no deadline" if r["max_step_ms"] is None else f"{r['max_step_ms']:g} ms"
        parts.append(
            f"{r['solver']} at {d}: largest step {r['max']:.2f} ms, {r['over']} of {r['steps']} over "
            f"{r['limit']:g} ms, {r['cut']} cut, {r['collisions']} collisions, mean cost {r['mean_cost']:.1f}"
        )
    reading = (
        f"Default scenario, seeds {seeds_text(seeds)}, wall clock (a deadline is honoured in CPU time; the stated "
        f"overhead is {data['overhead_ms']:g} ms): " + "; ".join(parts) + "."
    )
    solver, limit = t["solver"], t["max_step_ms"]
    md2 = family_markdown({solver: t}, list(t["families"]), None, ())
    reading2 = (
        f"{solver} at {limit:g} ms on the trap families ({t['instances']} instance(s) x {t['seeds']} seed(s) each): "
        f"{t['runs_with_collision']} of {t['runs']} runs with a collision ({t['collisions']} collisions), "
        f"{t['stalled_runs']} stalled, {t['cut']} of {t['steps']} steps cut by the deadline."
    )
    sf = steps_flag(ctx)
    cmds = tuple(
        f"python -m lab.benchmarks.deadline --solver {r['solver']} --max-step-ms {_limit(r['max_step_ms'])} "
        f"--seed0 {first} --seeds {n}{sf}"
        for r in rows
    )
    cmds += (
        f"mpc-track suite --solvers {solver} --families {labels(list(t['families']))} --instances {t['instances']} "
        f"--seeds {t['seeds']} --max-step-ms {limit:g}{sf}",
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
        snippets={"deadline": reading, "deadline-traps": reading2},
    )


PART = Part(
    "deadline",
    "Deadline mode",
    compute,
    render,
    "osqp at 1 ms, fatrop and ipopt at 3 ms, ipopt at 8 ms on traps",
    ("deadline", "deadline-traps"),
)
