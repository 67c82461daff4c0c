"""The answers to a disc on the path, side by side on trap layouts: one plan, candidate plans, the GPI value.

Per solver (osqp, ipopt by default) the answers of ``ANSWERS`` (each a variant: ``osqp[candidates=true]``
...), and GPI alone, on the same seeds, in one process.  Layouts: ``circle_trap`` and
``figure8_crossing`` (bundled scenarios), and three held out from every default's choice: ``circle-centred``
(circle.toml's reference, a disc centred on it at 225 deg), ``figure8-crossing`` (figure8.toml started
6 steps on, plus a disc on the self-crossing), ``corner-straight`` (corner.toml's L path, its disc moved
further along the straight), and ``default``.  Prints per layout and variant: mean closed-loop cost,
collisions, solver failures, the pooled step time median / p99 / max (ms) and the share of steps with
more than one candidate plan.  (``examples/10_two_answers_to_a_trap.py`` is the short form.)

    python -m lab.benchmarks.trap_layouts [--seeds 10] [--solvers osqp,ipopt] [--answers plain,candidates,terminal]
        [--layouts all] [--no-gpi]
"""

from __future__ import annotations

import dataclasses
import math
import sys

import numpy as np

from mpc.experiments import compare
from mpc.scenario import LissajousReference, Obstacle, Scenario, load_scenario

from ..results.core import seeds_text, table
from .common import add_seeds, add_steps, parser, print_blocks

#: answer -> the options that make it
ANSWERS = {
    "plain": "candidates=false",
    "candidates": "candidates=true",
    "terminal": "candidates=false,terminal=gpi",
    "both": "candidates=true,terminal=gpi",
}


def layouts() -> dict[str, Scenario]:
    """The layouts by name."""
    circle, figure8, corner = (load_scenario(name) for name in ("circle", "figure8", "corner"))
    a = math.radians(225.0)
    assert isinstance(figure8.reference, LissajousReference)
    (fa, fb), offset = figure8.reference.frequency, 6 * figure8.dt
    moved = figure8.replace(
        name="figure8-crossing", reference=dataclasses.replace(figure8.reference, phase=(fa * offset, fb * offset))
    )
    return {
        "circle_trap": load_scenario("circle_trap"),
        "figure8_crossing": load_scenario("figure8_crossing"),
        "circle-centred": circle.replace(
            name="circle-centred", obstacles=(Obstacle((1.5 * math.cos(a), 1.5 * math.sin(a)), 0.35),)
        ),
        "figure8-crossing": moved.replace(
            start=tuple(moved.reference_at(0)), obstacles=figure8.obstacles + (Obstacle((0.0, 0.0), 0.3),)
        ),
        "corner-straight": corner.replace(name="corner-straight", obstacles=(Obstacle((0.9, -1.0), 0.3),)),
        "default": Scenario.default(),
    }


def main(argv: list[str] | None = None) -> int:
    ap = parser(__doc__)
    ap.add_argument("--solvers", default="osqp,ipopt", help="the CECs, comma-separated")
    ap.add_argument("--answers", default="plain,candidates,terminal", help=f"of {', '.join(ANSWERS)}")
    ap.add_argument("--layouts", default="all")
    ap.add_argument("--no-gpi", action="store_true", help="leave GPI alone out")
    add_seeds(ap, 10, 0)
    add_steps(ap)
    args = ap.parse_args(argv)
    every = layouts()
    names = list(every) if args.layouts == "all" else args.layouts.split(",")
    variants = [f"{s}[{ANSWERS[a]}]" for s in args.solvers.split(",") for a in args.answers.split(",")]
    variants += [] if args.no_gpi else ["gpi"]
    seeds = list(range(args.first_seed, args.first_seed + args.seeds))
    rows = []
    for name in names:
        sc = every[name] if not args.steps else every[name].replace(steps=args.steps)
        result = compare(sc, variants, seeds)
        for label, runs in result.runs.items():
            ms = np.concatenate([r.step_ms for r in runs])
            cand = np.mean([np.mean(np.asarray([c or 1 for c in r.step_extras["candidates"]]) > 1) for r in runs])
            a = result.solvers[label]
            rows.append(
                [
                    name,
                    label,
                    f"{a['closed_loop_cost']['mean']:.1f}",
                    a["collisions"]["total"],
                    a["solver_failures"]["total"],
                    f"{np.median(ms):.3f} / {np.percentile(ms, 99):.3f} / {ms.max():.1f}",
                    f"{100 * cand:.0f} %",
                ]
            )
    head = [
        "layout",
        "variant",
        "cost",
        "collisions",
        "failures",
        "step median / p99 / max [ms]",
        "steps w/ candidates",
    ]
    print_blocks(table(head, rows), f"seeds {seeds_text(seeds)}, one process, variants side by side")
    return 0


if __name__ == "__main__":
    sys.exit(main())
