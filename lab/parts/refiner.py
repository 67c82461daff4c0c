"""The ``refiner`` part: the guided refiners checked against their guide (``GuideCheck``) on the cases that
undid them, on the held-out cases and a third set named before it ran, and the check's step time.  The study is
:mod:`lab.studies.refiner`.

``compute(ctx)`` runs the bundled ``held_corner`` at seeds 40-49 (``gpi``, the three guided presets, and each
with ``guide_check=false``), the held-out cases and the third set of docs/design.md (instances 5-7 x seeds 100-101
and 14-19 x seeds 2000-2002 of the trap families and ``held``: ``gpi`` and the presets), and the presets' step
times with and without the check side by side in one process.  ``render(data, ctx)`` writes the four tables, each
with a reading generated from its numbers.  ``ctx.quick``: held_corner at seed 48 alone, one ``held`` instance of
each set, the default scenario cut short.
"""

from __future__ import annotations

from typing import Any

from ..results.core import Context, Data, Part, PartOutput, block, quote, seeds_text, table
from ..studies.refiner import (
    ABOVE,
    FAMILIES,
    GUIDED,
    LAST,
    SETS,
    TIMING_CASES,
    TIMING_SEEDS,
    run_cases,
    share_text,
    step_times,
    summarize,
    timing_reading,
    timing_table,
    unchecked,
)

HELD = "held_corner"
HELD_SEEDS = tuple(range(40, 50))
#: the seed the design record follows step by step (it turned in place at the held point without the check)
FOCUS = 48
HELD_VARIANTS = ("gpi", *GUIDED, *(unchecked(g) for g in GUIDED))
SET_VARIANTS = ("gpi", *GUIDED)
LOOPS = ("on-path", "field", "gate", "crossing")
#: the named sets run per family: the held-out cases (checked on) and the third set (reported on)
SET_NAMES = ("held-out", "third")
#: the quick version: held_corner at the focus seed, one ``held`` instance and seed of each set, a short default run
QUICK: dict[str, Any] = {"held_seeds": (FOCUS,), "families": ("held",), "held-out": ((5,), (100,)),
                         "third": ((14,), (2000,)), "timing_cases": ("default:0",), "timing_seeds": (0,),
                         "timing_steps": 40}  # fmt: skip


def compute(ctx: Context) -> Data:
    """The three studies (quick: :data:`QUICK`).

    Parameters
    ----------
    ctx : Context
        Quick or full, the workers (the step times run in this process).

    Returns
    -------
    dict
        ``held`` (held_corner's seeds and its summary per variant, and the focus seed's runs), ``sets`` (per
        named set of :data:`SET_NAMES`: its families, instances, seeds and summary per family and variant),
        ``timing`` (its cases, seeds, steps and rows per preset): JSON-able.
    """
    held_seeds = ctx.pick(HELD_SEEDS, QUICK["held_seeds"])
    held_rows = run_cases([HELD], held_seeds, HELD_VARIANTS, ctx.workers)
    families = ctx.pick(FAMILIES, QUICK["families"])
    sets = {}
    for name in SET_NAMES:
        instances, seeds = ctx.pick(SETS[name], QUICK[name])
        cases = [f"{f}:{i}" for f in families for i in instances]
        sets[name] = {
            "families": list(families),
            "instances": list(instances),
            "seeds": list(seeds),
            "summary": summarize(run_cases(cases, seeds, SET_VARIANTS, ctx.workers), SET_VARIANTS),
        }
    timing_cases = ctx.pick(TIMING_CASES, QUICK["timing_cases"])
    timing_seeds = ctx.pick(TIMING_SEEDS, QUICK["timing_seeds"])
    timing_steps = ctx.pick(None, QUICK["timing_steps"])
    return {
        "held": {
            "case": HELD,
            "seeds": list(held_seeds),
            "focus": FOCUS,
            "summary": summarize(held_rows, HELD_VARIANTS, by_family=False),
            "focus_runs": [r for r in held_rows if r["seed"] == FOCUS],
        },
        "sets": sets,
        "timing": {
            "cases": list(timing_cases),
            "seeds": list(timing_seeds),
            "steps": timing_steps,
            "rows": step_times(timing_cases, timing_seeds, GUIDED, timing_steps),
        },
    }


def _held_block(d: Data) -> tuple[str, str]:
    """held_corner's table and reading."""
    rows = d["summary"]
    head = ["variant", "mean cost", "over gpi's", "largest run", f"runs above {ABOVE:.2f}x",
            "colliding runs (steps)", "guide's control", f"last {LAST} steps' cost"]  # fmt: skip
    cells = [
        [
            f"`{s['variant']}`",
            f"{s['mean_cost']:.2f}",
            f"{s['over']:.3f}",
            f"{s['largest']:.3f}",
            f"{len(s['above'])}" + (f" ({_seeds(s['above'])})" if s["above"] else ""),
            f"{s['colliding_runs']} ({s['collision_steps']})",
            share_text(s["guide_share"]),
            f"{s['last_cost']:.1f}",
        ]
        for s in rows
    ]
    by = {s["variant"]: s for s in rows}
    checked = [by[g] for g in GUIDED if g in by]
    off = [by[unchecked(g)] for g in GUIDED if unchecked(g) in by]
    collided = [s["variant"] for s in rows if s["colliding_runs"]]
    at_most = [s["variant"] for s in checked if s["over"] <= 1.0]
    with_check = ", ".join(f"{s['variant']} {s['over']:.3f} (largest run {s['largest']:.3f})" for s in checked)
    without = ", ".join(f"{s['variant']} {s['over']:.3f} ({s['largest']:.3f})" for s in off)
    reading = (
        f"held_corner, {_seeds(d['seeds'])}, mean cost over gpi's: with the check {with_check}; at most "
        f"gpi's: {', '.join(at_most) if at_most else 'none'}. Without it {without}. The check applied the guide's "
        f"control on {_share_range(checked)} of the steps. Colliding runs: {', '.join(collided) or 'none'}."
    )
    return table(head, cells), reading


def _seeds(seeds: list[int]) -> str:
    return f"seed {seeds[0]}" if len(seeds) == 1 else f"seeds {seeds_text(seeds)}"


def _share_range(rows: list[dict[str, Any]]) -> str:
    shares = [s["guide_share"] for s in rows if s["guide_share"] is not None]
    if not shares:
        return "none"
    lo, hi = share_text(min(shares)), share_text(max(shares))
    return lo if lo == hi else f"{lo.removesuffix(' %')}-{hi}"


def _focus_reading(d: Data) -> str:
    """The focus seed's runs: the last steps' cost and their largest heading error per variant."""
    runs = {r["label"]: r for r in d["focus_runs"]}
    if "gpi" not in runs:
        return ""
    g = runs["gpi"]
    parts = [
        f"{unchecked(p)} {runs[unchecked(p)]['last_cost']:.1f} ({runs[unchecked(p)]['last_heading']:.2f} rad), "
        f"{p} {runs[p]['last_cost']:.1f} ({runs[p]['last_heading']:.2f} rad)"
        for p in GUIDED
        if p in runs and unchecked(p) in runs
    ]
    return (
        f"Seed {d['focus']}, the last {LAST} steps (at the held point), their cost and largest heading error: gpi "
        f"{g['last_cost']:.1f} ({g['last_heading']:.2f} rad); " + "; ".join(parts) + "."
    )


def _set_block(d: Data, named_before: bool) -> tuple[str, str]:
    """A named set's table (per family: each preset's mean cost over gpi's and its share of the guide's control)
    and reading (``named_before``: the set was named before it ran)."""
    rows = d["summary"]
    by = {(s["family"], s["variant"]): s for s in rows}
    fams = list(dict.fromkeys(s["family"] for s in rows))
    head = ["family", "runs", *(f"`{p}` over gpi's" for p in GUIDED), *(f"`{p}` guide's control" for p in GUIDED)]
    cells = []
    for f in fams:
        cells.append(
            [
                f,
                by[(f, "gpi")]["runs"],
                *(f"{by[(f, p)]['over']:.3f}" for p in GUIDED),
                *(share_text(by[(f, p)]["guide_share"]) for p in GUIDED),
            ]
        )
    overall = fams[-1]
    above = [f"{p} on {f} ({by[(f, p)]['over']:.3f})" for f in fams if f != "all" for p in GUIDED
             if by[(f, p)]["over"] > 1.0]  # fmt: skip
    largest = ", ".join(f"{p} {by[(overall, p)]['largest']:.3f}" for p in GUIDED)
    collided = sum(by[(overall, v)]["colliding_runs"] for v in ("gpi", *GUIDED))

    def shares(group: tuple[str, ...]) -> str:
        return _share_range([by[(f, p)] for f in group if f in fams for p in GUIDED])

    groups = [("the loop families", LOOPS), ("waypoints", ("waypoints",)), ("held", ("held",))]
    applied = "; ".join(f"{name} {shares(g)}" for name, g in groups if any(f in fams for f in g))
    named = ", named before they ran" if named_before else ""
    reading = (
        f"Instance{'s' if len(d['instances']) > 1 else ''} {seeds_text(d['instances'])} x {_seeds(d['seeds'])}{named}. "
        f"Mean cost over gpi's above 1.000 in a family: {', '.join(above) if above else 'none'}; the largest single "
        f"run over gpi's: {largest}; colliding runs of all four controllers: {collided}. The guide's control was "
        f"applied on {applied} of the steps."
    )
    return table(head, cells), reading


def _set_command(name: str, d: Data, workers: int) -> str:
    """The command that runs a named set as the part ran it (the whole set, or the quick version's cases)."""
    if (tuple(d["instances"]), tuple(d["seeds"])) == SETS[name]:
        return (
            f"python -m lab.benchmarks.refiner --sets {name} --families {','.join(d['families'])} --workers {workers}"
        )
    cases = ",".join(f"{f}:{i}" for f in d["families"] for i in d["instances"])
    return f"python -m lab.benchmarks.refiner --cases {cases} --seeds {seeds_text(d['seeds'])} --workers {workers}"


def render(data: Data, ctx: Context) -> PartOutput:
    """The three tables and their readings from :func:`compute`'s numbers.

    Parameters
    ----------
    data : mapping
        :func:`compute`'s output.
    ctx : Context
        Quick or full, the workers.

    Returns
    -------
    PartOutput
    """
    held_table, held_reading = _held_block(data["held"])
    focus = _focus_reading(data["held"])
    t = data["timing"]
    timing_md, timing_text = timing_table(t["rows"]), timing_reading(t["rows"])
    steps = f", {t['steps']} steps" if t["steps"] else ""
    w = ctx.workers
    sets = {name: _set_block(d, name == "third") for name, d in data["sets"].items()}
    titles = {"held-out": "The held-out cases", "third": "The third set"}
    blocks = [
        block(held_table, f"{held_reading}\n\n{focus}", f"The bundled {HELD} (a held end, a start off the path), "
              f"{_seeds(data['held']['seeds'])}, every variant on the same noise:"),
        *(block(md, reading, f"{titles.get(name, name)}, per family ({', '.join(data['sets'][name]['families'])}), "
                "each preset's mean cost over gpi's on the same runs and the share of steps on which its check "
                "applied the guide's control:") for name, (md, reading) in sets.items()),
        block(timing_md, timing_text, f"Step time, each preset with and without the check in one process, the two "
              f"asked every step from the same state, in turn first (cases {', '.join(t['cases'])}, "
              f"{_seeds(t['seeds'])}{steps}; each follows the other's call, so both run with colder caches than "
              "alone):"),
    ]  # fmt: skip
    quick = " --quick" if ctx.quick else ""
    held_variants = ",".join(HELD_VARIANTS)
    commands = (
        f"python -m lab results --parts refiner --workers {w}{quick}",
        f"python -m lab.benchmarks.refiner --cases {HELD} --seeds {seeds_text(data['held']['seeds'])} "
        f"--variants {quote(held_variants)} --workers {w}",
        *(_set_command(name, d, w) for name, d in data["sets"].items()),
        f"python -m lab.benchmarks.refiner --timing --cases {','.join(t['cases'])} --seeds "
        f"{seeds_text(t['seeds'])}" + (f" --steps {t['steps']}" if t["steps"] else ""),
    )
    snippets = {
        "refiner-held-corner": f"{held_table}\n\n{held_reading}",
        "refiner-held-point": focus,
        **{f"refiner-{name}": f"{md}\n\n{reading}" for name, (md, reading) in sets.items()},
        "refiner-step": f"{timing_md}\n\n{timing_text}",
    }
    return PartOutput(blocks=tuple(blocks), commands=commands, snippets=snippets)


PART = Part(
    name="refiner",
    title="The guided refiners checked against their guide",
    compute=compute,
    render=render,
    summary="held_corner seeds 40-49 with and without the check, the held-out and third sets per family over "
    "GPI's, the check's step time",
    offers=(
        "refiner-held-corner",
        "refiner-held-point",
        "refiner-held-out",
        "refiner-third",
        "refiner-step",
    ),
)
