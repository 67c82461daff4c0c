"""The ``traps`` part: the trap families (a disc on or beside the path), 5 instances x 10 seeds, the answers to a
disc on the path side by side; and the README's "which controller" table, composed from it and ``compare``."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

from ..results.core import Context, Data, Part, PartOutput, Snippet, block, leaders, pct, table
from .common import (
    GUIDED,
    QUICK_STEPS,
    TRAP_FAMILIES,
    TRAP_INSTANCES,
    TRAP_SEEDS,
    family_data,
    family_markdown,
    labels,
)

#: the trap table; osqp-gpi[candidates=true] says what candidate plans add to a guide
SOLVERS = (
    "gpi",
    "osqp",
    "ipopt",
    "osqp[terminal=gpi]",
    "ipopt[terminal=gpi]",
    *GUIDED,
    "osqp-gpi[candidates=true]",
)
COST_FAMILIES = ("on-path", "field", "gate", "crossing")
YARDSTICK = "gpi"
#: an option to know, on the same runs, in a table of its own beside osqp[terminal=gpi] and gpi: two QPs a step
OPTIONS = ("osqp[terminal=gpi,sqp_iters=2,eps_abs=0.001,eps_rel=0.001]",)
OPTIONS_BESIDE = ("osqp[terminal=gpi]", "gpi")


def compute(ctx: Context) -> dict[str, Any]:
    """Every solver of :data:`SOLVERS` and :data:`OPTIONS` on the trap families' runs.

    Parameters
    ----------
    ctx : Context
        The run's context.

    Returns
    -------
    dict
        ``instances``, ``seeds``, ``steps``, ``families``, ``cost_families``, ``yardstick``, ``solvers`` and
        ``options`` (each :func:`~lab.parts.common.family_data`'s numbers, in their tables' row order).
    """
    from mpc.suite.runner import run_suite

    instances, seeds = ctx.pick((TRAP_INSTANCES, TRAP_SEEDS), (1, 1))
    steps = ctx.pick(None, QUICK_STEPS)
    everyone = list(dict.fromkeys([*SOLVERS, *OPTIONS]))
    result = run_suite(everyone, labels(TRAP_FAMILIES), instances, seeds, workers=ctx.workers, steps=steps)
    yard = YARDSTICK if YARDSTICK in result.solvers else result.solvers[0]
    beside = [s for s in OPTIONS_BESIDE if s in result.solvers and s not in OPTIONS]
    return {
        "instances": instances,
        "seeds": seeds,
        "steps": steps,
        "families": list(TRAP_FAMILIES),
        "cost_families": list(COST_FAMILIES),
        "yardstick": yard,
        "solvers": family_data(result, TRAP_FAMILIES, yard, COST_FAMILIES, SOLVERS),
        "options": family_data(result, TRAP_FAMILIES, yard, COST_FAMILIES, [*beside[:1], *OPTIONS, *beside[1:]]),
    }


def render(data: Data, ctx: Context) -> PartOutput:
    """The two tables (the first is the ``traps`` snippet) and their readings.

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
    fams, cost_fams, yard = data["families"], data["cost_families"], data["yardstick"]
    main, options = data["solvers"], data["options"]
    md = family_markdown(main, fams, yard, cost_fams)
    md2 = family_markdown(options, fams, yard, cost_fams)
    reading2 = (
        "On the same runs: "
        + "; ".join(
            f"{s}: {d['runs_with_collision']} runs with a collision, {d['stalled_runs']} stalled, "
            f"{d['cost_over_yardstick']:.3f} of {yard}'s cost, step median / p99 {d['step_ms']['median']:.2f} / "
            f"{d['step_ms']['p99']:.1f} ms"
            for s, d in options.items()
            if s != yard
        )
        + "."
    )
    clean = [s for s, d in main.items() if not d["runs_with_collision"] and not d["stalled_runs"]]
    reading = (
        f"{data['instances']} instance(s) x {data['seeds']} seed(s) per family, {main[yard]['runs']} runs per solver. "
        "Runs with a collision in all: "
        + ", ".join(f"{s} {d['runs_with_collision']}" for s, d in main.items())
        + f"; neither collisions nor stalls: {', '.join(clean) if clean else 'none'}. Mean cost over {yard}'s on the "
        "same runs of the four trap families: "
        + ", ".join(f"{s} {d['cost_over_yardstick']:.3f}" for s, d in main.items() if s != yard)
        + "."
    )
    flags = f" --steps {QUICK_STEPS}" if ctx.quick else ""
    common = (
        f"--families {labels(fams)} --instances {data['instances']} --seeds {data['seeds']}{flags} "
        f"--workers {ctx.workers}"
    )
    return PartOutput(
        snippets={"traps": md, "traps-reading": reading, "traps-options": reading2},
        blocks=(
            block(md, reading, "Runs with a collision (collisions), stalls if any, per family; step times pooled:"),
            block(md2, reading2, "An option to know, on the same runs: osqp with the GPI value and two QPs a step:"),
        ),
        commands=(
            f'mpc-track suite --solvers "{labels(list(main))}" {common}',
            f'mpc-track suite --solvers "{labels(list(options))}" {common}',
        ),
    )


def which_controller(data: Mapping[str, Data]) -> str:
    """The README's "which controller" table: the default scenario (``compare``) and the trap families (``traps``).

    Parameters
    ----------
    data : mapping
        The ``compare`` and ``traps`` parts' numbers.

    Returns
    -------
    str
        A markdown table and a line of reading.
    """
    cmp = data["compare"]["solvers"]
    traps = data["traps"]["solvers"]
    yard_c = "ipopt" if "ipopt" in cmp else next(iter(cmp))
    yard_t = data["traps"]["yardstick"]
    rows = []
    for s in dict.fromkeys([*cmp, *traps]):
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


PART = Part(
    "traps",
    "The trap families on more runs",
    compute,
    render,
    "five families x 5 instances x 10 seeds",
    ("traps", "traps-reading", "traps-options"),
)
SNIPPETS = (Snippet("which-controller", ("compare", "traps"), which_controller),)
