"""The ``gym`` part: a random agent and the obstacle-blind ``baseline`` driven through the Gymnasium environment on
the trap families' report cases, with and without the safety shield as a wrapper; the wrapper's time per step beside
the filter's.  The study is :mod:`lab.studies.gym`."""

from __future__ import annotations

from mpc.controllers.shield import DEFAULT_EPS, DEFAULT_SLACK

from ..results.core import Context, Data, Part, PartOutput, block, seeds_text, table
from ..studies.gym import (
    CASES,
    FIGURE_CASE,
    OVERHEAD_SEEDS,
    QUICK,
    SETTINGS,
    SUMMARY_HEAD,
    TRAPS,
    figure_runs,
    overhead,
    run_cases,
    setting_label,
    summarize,
    summary_reading,
    summary_rows,
    write_figure,
)

FIGURE = "gym_agents.png"


def compute(ctx: Context) -> Data:
    """The part's runs: the report cases (quick: one short waypoint run), the overhead and the figure's runs.

    Parameters
    ----------
    ctx : lab.results.core.Context
        Quick or full, the workers.

    Returns
    -------
    dict
        ``cases`` (what ran), ``summary`` (:func:`~lab.studies.gym.summarize`), ``overhead``
        (:func:`~lab.studies.gym.overhead`), ``figure`` (the case the figure shows): JSON-able.
    """
    instances, seeds = CASES["report"]
    families = ctx.pick(TRAPS, QUICK["families"])
    instances = ctx.pick(instances, QUICK["instances"])
    seeds = ctx.pick(seeds, QUICK["seeds"])
    steps = ctx.pick(None, QUICK["steps"])
    records = run_cases(families, instances, seeds, SETTINGS, steps=steps, workers=ctx.workers)
    summary = summarize(records)
    family, instance, seed = ctx.pick(FIGURE_CASE, (families[0], instances[0], QUICK["seeds"][0]))
    figure = figure_runs(family, instance, seed, steps)
    write_figure(figure, ctx.folder / FIGURE)
    return {
        "cases": {
            "families": list(families),
            "instances": list(instances),
            "seeds": "suite" if seeds is None else list(seeds),
            "steps": steps,
            "settings": [setting_label(x) for x in SETTINGS],
        },
        "summary": summary,
        "overhead": overhead(families, ctx.pick(OVERHEAD_SEEDS, (0,)), steps),
        "figure": {k: v for k, v in figure.items() if k != "runs"},
    }


def render(data: Data, ctx: Context) -> PartOutput:
    """The part's tables (each with its reading), figure and commands from :func:`compute`'s data.

    Parameters
    ----------
    data : mapping
        :func:`compute`'s output.
    ctx : lab.results.core.Context
        Quick or full, the output folder.

    Returns
    -------
    PartOutput
    """
    from mpc.gym.wrapper import WRAPPER_EPS, WRAPPER_HORIZON, WRAPPER_SLACK

    cases = data["cases"]
    fams = ",".join(cases["families"])
    inst = cases["instances"]
    seeds = (
        "the suite's seeds (10 i .. 10 i + 9 for instance i)"
        if cases["seeds"] == "suite"
        else (f"seeds {seeds_text(cases['seeds'])}")
    )
    steps = f", {cases['steps']} steps" if cases["steps"] else ""
    summary = data["summary"]
    shield_table, shield_reading = table(SUMMARY_HEAD, summary_rows(summary)), summary_reading(summary)
    blocks = [
        block(
            shield_table,
            shield_reading,
            f"Agents through the Gymnasium environment on {fams}, instances {seeds_text(inst)} with {seeds}{steps}; "
            "each run without the wrapper and with it (the same noise), every run its full length; "
            f"ShieldWrapper() is the wrapper's defaults (eps = {WRAPPER_EPS:g}, slack = {WRAPPER_SLACK:g}, H = "
            f"{WRAPPER_HORIZON}), eps = {DEFAULT_EPS:g}, slack = {DEFAULT_SLACK:g} the controllers' shield defaults:",
        )
    ]
    o = data["overhead"]
    names = {
        "env_step": "environment step, unwrapped",
        "wrapped_step": "step through the wrapper",
        "overhead": "the wrapper's overhead (its own time)",
        "filter": "the filter alone (Shield.decide)",
    }
    rows = [
        [names[k], f"{v['median']:.4f}", f"{v['p90']:.4f}", f"{v['p99']:.4f}", f"{v['max']:.3f}", v["steps"]]
        for k, v in o.items()
    ]
    overhead_reading = (
        f"The wrapper adds a median {o['overhead']['median']:.4f} ms a step (p99 {o['overhead']['p99']:.4f} ms), "
        f"of which the filter itself is {o['filter']['median']:.4f} ms; the environment's own step is "
        f"{o['env_step']['median']:.4f} ms."
    )
    blocks.append(
        block(
            table(["per step [ms]", "median", "p90", "p99", "max", "steps"], rows),
            overhead_reading,
            "Time per step, one process, side by side (the first instance of each family, both agents):",
        )
    )
    fig = ctx.folder / FIGURE
    f = data["figure"]
    blocks.append(
        f"Figure ({FIGURE}): both agents on {f['family']}/{f['instance']}, seed {f['seed']}, without the "
        "wrapper (red) and with it (blue)."
    )
    commands = (
        f"python -m lab results --parts gym --workers {ctx.workers}{' --quick' if ctx.quick else ''}",
        f"python -m lab.benchmarks.gym --cases report --workers {ctx.workers}",
    )
    snippets = {"gym-shield": f"{shield_table}\n\n{shield_reading}", "gym-overhead": overhead_reading}
    return PartOutput(blocks=tuple(blocks), commands=commands, figures=(fig,), snippets=snippets)


PART = Part(
    name="gym",
    title="Gymnasium: any agent under the shield",
    compute=compute,
    render=render,
    summary="a random agent and baseline through the Gymnasium environment on the trap families, with and "
    "without ShieldWrapper: collisions, corrections, cost, the wrapper's time per step",
    offers=("gym-shield", "gym-overhead"),
)
