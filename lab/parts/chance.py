"""The ``chance`` part: the chance constraints' step-time overhead (each seed run with and without them, in turn)
and their effect family by family."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from mpc.scenario import Scenario

from ..results.core import Context, Data, Part, PartOutput, block, pct, seeds_text, table
from .common import QUICK_STEPS, default_scenario, family_data, family_markdown, labels, seed_count, steps_flag

SOLVERS = ("osqp", "ipopt")
SEEDS = (10, 8)  # first seed, count
FAMILY_SOLVERS = ("ipopt", "ipopt[risk=none]", "osqp", "osqp[risk=none]")
FAMILY_INSTANCES, FAMILY_SEEDS = 5, 4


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
    from mpc.registry import make_controller
    from mpc.simulate import simulate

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


def compute(ctx: Context) -> dict[str, Any]:
    """The overhead seed by seed, then every family with the chance constraints on and off.

    Parameters
    ----------
    ctx : Context
        The run's context.

    Returns
    -------
    dict
        ``seeds`` (first, count), ``instances``, ``family_seeds``, ``overhead`` (per solver
        :func:`chance_overhead`) and ``families`` (:func:`~lab.parts.common.family_data`'s numbers).
    """
    from mpc.suite.runner import run_suite

    sc = default_scenario(ctx)
    first, n = SEEDS[0], seed_count(ctx, SEEDS[1], 2)
    seeds = list(range(first, first + n))
    rows = {s: chance_overhead(s, sc, seeds) for s in SOLVERS}
    instances, fseeds = ctx.pick((FAMILY_INSTANCES, FAMILY_SEEDS), (1, 1))
    steps = ctx.pick(None, QUICK_STEPS)
    suite = run_suite(list(FAMILY_SOLVERS), "all", instances, fseeds, workers=ctx.workers, steps=steps)
    return {
        "seeds": [first, n],
        "instances": instances,
        "family_seeds": fseeds,
        "overhead": rows,
        "families": family_data(suite, suite.families, None, ()),
    }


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
    rows, fam = data["overhead"], data["families"]
    t1, r1 = chance_table(rows)
    families = list(next(iter(fam.values()))["families"])
    t2 = family_markdown(fam, families, None, ())
    r2 = (
        "Runs with a collision in all: "
        + ", ".join(f"{s} {d['runs_with_collision']} ({d['collisions']})" for s, d in fam.items())
        + "; stalled runs: "
        + ", ".join(f"{s} {d['stalled_runs']}" for s, d in fam.items())
        + "."
    )
    sf = steps_flag(ctx)
    first, n = data["seeds"]
    return PartOutput(
        blocks=(
            block(t1, r1, "Step-time overhead, default scenario:"),
            block(t2, r2, "Family by family: runs with a collision (collisions), stalls if any · mean cost:"),
        ),
        snippets={"chance-overhead": r1, "chance-families": r2},
        commands=(
            f"python -m lab.benchmarks.chance --solvers {labels(list(rows))} --first-seed {first} --seeds {n}{sf}",
            f'mpc-track suite --solvers "{labels(list(fam))}" --families all --instances {data["instances"]} '
            f"--seeds {data['family_seeds']}{sf} --workers {ctx.workers}",
        ),
    )


PART = Part(
    "chance",
    "The chance constraints: step time and families",
    compute,
    render,
    "overhead and family table",
    ("chance-overhead", "chance-families"),
)
