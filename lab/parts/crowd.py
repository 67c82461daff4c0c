"""The ``crowd`` part: the moving world in T-MPC++'s protocol (4 / 8 / 12 social-force pedestrians, reactive and blind,
every solver on the same episodes), the patrol family's scheduled movers, step time against the number of agents,
and the ``cv`` predictor's check on held-out seeds.  The study is :mod:`lab.studies.crowd`."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from ..results.core import Context, Data, Part, PartOutput, block, quote, seeds_text, table
from ..studies import crowd as study

FIGURE = "crowd_blind8.png"
BLIND, REACTIVE = ("3", "4", "5"), ("0", "1", "2")
UNSHIELDED = ("osqp-gpi", "ipopt", "osqp", "gpi", "baseline")
SHIELDED = "osqp-gpi[shield=dp]"
#: the shield's agent term alone (the MPC's agent rows off)
SHIELD_ALONE = "osqp-gpi[shield=dp,agent_slots=0]"


def compute(ctx: Context) -> Data:
    """The protocol's runs, the patrol runs, the timing, the calibration and the figure (quick: a small version).

    Parameters
    ----------
    ctx : lab.results.core.Context
        Quick or full, the workers.

    Returns
    -------
    dict
        ``cases``, ``protocol`` (:func:`lab.studies.crowd.protocol_table`), ``patrol``, ``timing``,
        ``calibration``, ``wall_s``: JSON-able.
    """
    q = study.QUICK
    settings = ctx.pick(study.SETTINGS, q["settings"])
    seeds = ctx.pick(study.PART_SEEDS, q["seeds"])
    steps = ctx.pick(None, q["steps"])
    runs = study.protocol(settings, seeds, steps=steps, workers=ctx.workers)
    patrol = study.patrol(
        ctx.pick(study.PATROL_INSTANCES, q["patrol"]), ctx.pick(study.PATROL_SEEDS, q["patrol_seeds"]),
        steps=steps, workers=ctx.workers,
    )  # fmt: skip
    timing = study.timing(seeds=ctx.pick(study.TIMING_SEEDS, (0,)), steps=steps)
    calibration = study.calibration(seeds=ctx.pick(study.CALIBRATION_SEEDS, (2000,)), steps=ctx.pick(240, 60))
    instance, seed = study.FIGURE_CASE
    study.write_figure(study.figure_runs(instance, ctx.pick(seed, 0), steps), ctx.folder / FIGURE)
    counts = {str(i): list(_setting(i)) for i in settings}
    return {
        "cases": {"settings": counts, "seeds": list(seeds), "steps": steps or study.crowd_scenario(0).steps},
        "protocol": study.protocol_table(runs),
        "patrol": patrol,
        "timing": timing,
        "calibration": calibration,
        "wall_s": {"protocol": runs["wall_s"], "patrol": patrol["wall_s"]},
    }


def _setting(instance: int) -> tuple[int, bool]:
    from mpc.suite.families import crowd_setting

    return crowd_setting(instance)


def _name(counts: Mapping[str, Any], i: str) -> str:
    n, reactive = counts[i]
    return f"{'reactive' if reactive else 'blind'} {n}"


def protocol_blocks(data: Data) -> tuple[list[str], dict[str, str]]:
    """The protocol's two tables with their readings, and the snippets."""
    cases, proto = data["cases"], data["protocol"]
    settings = list(proto)
    counts = cases["settings"]
    solvers = list(next(iter(proto.values())))
    runs = next(iter(next(iter(proto.values())).values()))["runs"]
    head = ["solver", *(_name(counts, i) for i in settings)]
    contacts = [
        [s, *(f"{proto[i][s]['runs_with_moving_contact']} · {proto[i][s]['moving_contacts_per_run']:.2f}"
              for i in settings)]
        for s in solvers
    ]  # fmt: skip
    head2 = ["solver", *(f"cost / agent-free, {_name(counts, i)}" for i in settings), "static-disc runs",
             "least gap [m]"]  # fmt: skip
    costs = [
        [s, *(f"{proto[i][s].get('cost_vs_agent_free', float('nan')):.2f}" for i in settings),
         str(sum(proto[i][s]["runs_with_static_collision"] for i in settings)),
         f"{min(proto[i][s]['min_agent_distance'] for i in settings):.3f}"]
        for s in solvers
    ]  # fmt: skip
    reading = shield_reading(proto, counts)
    t1 = table(head, contacts)
    t2 = table(head2, costs)
    caption = (
        f"T-MPC++'s protocol on the problem's layout: {runs} episodes a setting (seeds {seeds_text(cases['seeds'])}, "
        f"{cases['steps']} steps of 0.5 s, the same for every solver), pedestrians r 0.3 m at 0.8-1.2 m/s crossing "
        "edge to edge; each cell: runs with a contact begun while the robot moved (v > 0.05 m/s) · such contacts "
        "per run, judged on the continuous motion:"
    )
    blocks = [
        block(t1, reading, caption),
        block(t2, cost_reading(proto, counts),
              "Cost over the same seed's run without the pedestrians (summed over the episodes), runs that touched a "
              "static disc (all settings), and the least gap to a pedestrian's edge:"),
    ]  # fmt: skip
    return blocks, {"crowd-protocol": f"{t1}\n\n{reading}", "crowd-cost": t2}


def shield_reading(proto: Mapping[str, Any], counts: Mapping[str, Any]) -> str:
    """What the blind settings say about the shield's agent term (the figures of the table)."""
    blind = [i for i in proto if not counts[i][1]]
    parts = []
    for i in blind:
        row = proto[i]
        if SHIELDED not in row:
            continue
        fewest = min((row[s]["moving_contacts_per_run"], s) for s in UNSHIELDED if s in row)
        got = row[SHIELDED]["moving_contacts_per_run"]
        cut = 100.0 * (1.0 - got / fewest[0]) if fewest[0] > 0 else float("nan")
        alone = f"; the shield alone {row[SHIELD_ALONE]['moving_contacts_per_run']:.2f}" if SHIELD_ALONE in row else ""
        parts.append(f"{_name(counts, i)}: {got:.2f} against {fewest[0]:.2f} ({fewest[1]}, {cut:.0f} % fewer{alone})")
    reactive = [i for i in proto if counts[i][1]]
    solvers = list(next(iter(proto.values())))
    text = (
        "Contacts while moving per run, with the shield's agent term against the fewest of any unshielded solver, on "
        "the blind crowds: " + "; ".join(parts) + "."
        if parts
        else ""
    )
    if reactive:
        runs = sum(proto[i][solvers[0]]["runs"] for i in reactive)
        hit = {s: sum(proto[i][s]["runs_with_moving_contact"] for i in reactive) for s in solvers}
        clean = [s for s, n in hit.items() if n == 0]
        text += (
            f" Reactive crowds, runs with a contact while moving (of {runs}): "
            + ", ".join(f"{s} {n}" for s, n in hit.items())
            + (f" (none for {', '.join(clean)})" if clean else "")
            + "; reactive pedestrians step aside too, and the MPCs keep their plans out of the predicted ones."
        )
    return text.strip()


def cost_reading(proto: Mapping[str, Any], counts: Mapping[str, Any]) -> str:
    """The cost of the shield's agent term, and the static discs."""
    bits = []
    for i in proto:
        row = proto[i]
        if SHIELDED in row and "cost_vs_agent_free" in row[SHIELDED]:
            bits.append(f"{_name(counts, i)} {row[SHIELDED]['cost_vs_agent_free']:.2f}x")
    static = {
        s: sum(proto[i][s]["runs_with_static_collision"] for i in proto)
        for s in next(iter(proto.values()))
        if s != "baseline"
    }
    unshielded = []
    for s in (s for s in UNSHIELDED if s in static):
        ratios = [proto[i][s].get("cost_vs_agent_free") for i in proto]
        if all(r is not None for r in ratios):
            unshielded.append(f"{s} {min(ratios):.2f}-{max(ratios):.2f}x")
    alone = [
        f"{_name(counts, i)} {proto[i][SHIELD_ALONE]['cost_vs_agent_free']:.2f}x"
        for i in proto
        if "cost_vs_agent_free" in proto[i].get(SHIELD_ALONE, {})
    ]
    touched = [f"{s} {n}" for s, n in static.items() if n]
    return (
        f"The shield's agent term costs {', '.join(bits)} of the pedestrian-free run (it stops, slows or turns away "
        "rather than meet a pedestrian)"
        + (f"; the shield alone, without the MPC's agent rows ({SHIELD_ALONE}), {', '.join(alone)}" if alone else "")
        + ". Without the shield, over the settings: "
        + ", ".join(unshielded)
        + " (the MPCs plan round the predicted pedestrians and stop where a step would meet one; gpi does not see "
        "them). Runs touching a static disc, every solver but the obstacle-blind baseline: "
        + (", ".join(touched) if touched else "0")
        + "."
    )


def patrol_block(data: Data) -> tuple[str, str]:
    """The patrol table and its reading."""
    p = data["patrol"]
    summary = p["summary"]
    rows = [
        [s, str(a["runs"]), str(a["runs_with_mover_collision"]), f"{a['moving_contacts_per_run']:.2f}",
         str(a["runs_with_static_collision"]),
         f"{a['cost_vs_agent_free']:.2f}" if a.get("cost_vs_agent_free") else "n/a"]
        for s, a in summary.items()
    ]  # fmt: skip
    t = table(["solver", "runs", "runs touching a mover", "contacts while moving / run", "static-disc runs",
               "cost / agent-free"], rows)  # fmt: skip
    clear = [s for s, a in summary.items() if a["runs_with_mover_collision"] == 0]
    kinds = ", ".join(f"{i}: {v['movers']} {v['kind']}" for i, v in p["instances"].items())
    reading = (
        f"Scheduled movers (patrol instances {kinds}): no run touching a mover for {', '.join(clear) or 'none'}. "
        "gpi and the guides of the guided presets see the movers (the DP's collision term, stage by stage); the "
        "MPCs keep their plans out of the movers' known futures (every predictor gives them exactly)."
    )
    return block(t, reading, "The patrol family (scheduled movers crossing the path, every controller knows them):"), (
        f"{t}\n\n{reading}"
    )


def timing_block(data: Data) -> tuple[str, str]:
    """Step time against the number of pedestrians."""
    timing = data["timing"]
    counts = list(next(iter(timing.values())))
    rows = []
    for s, by_n in timing.items():
        base = by_n[counts[0]]["median"]
        rows.append(
            [s, *(f"{by_n[n]['median']:.3f} / {by_n[n]['p99']:.3f}" for n in counts),
             f"{by_n[counts[-1]]['median'] / base:.2f}x" if base > 0 else "n/a"]
        )  # fmt: skip
    t = table(["solver", *(f"{n} pedestrians: median / p99 [ms]" for n in counts), f"median, {counts[-1]} / 0"], rows)
    og = timing.get("osqp-gpi", {})
    reading = (
        f"osqp-gpi takes a median {og[counts[-1]]['median']:.3f} ms (p99 {og[counts[-1]]['p99']:.3f} ms) a step among "
        f"{counts[-1]} pedestrians against {og[counts[0]]['median']:.3f} ms without (the pedestrians' forecast and "
        "the MPC's solve; the shielded preset adds the agent term's probabilities)."
        if og
        else ""
    )
    return block(t, reading, "Step time against the number of blind pedestrians, one process, side by side:"), (
        f"{t}\n\n{reading}"
    )


def calibration_block(data: Data) -> tuple[str, str]:
    """The cv predictor on held-out seeds."""
    c = data["calibration"]
    rows = [
        [f"{tau} s", f"{v['p90_m']:.2f}", f"{v['rms_axis_m']:.3f}", f"{v['predicted_std_m']:.3f}",
         f"{100 * v['inside_1sigma']:.0f} %", f"{100 * v['inside_2sigma']:.0f} %", str(v["samples"])]
        for tau, v in c["taus"].items()
    ]  # fmt: skip
    t = table(["look-ahead", "error p90 [m]", "error RMS per axis [m]", "predicted s [m]", "within s",
               "within 2 s", "samples"], rows)  # fmt: skip
    taus = c["taus"]
    first, last = next(iter(taus.values())), list(taus.values())[-1]
    reading = (
        f"The constant-velocity forecast against blind crowds of {c['count']} on the held-out seeds "
        f"{seeds_text(c['seeds'])} (its covariance was fitted on seeds 1000-1009): the error's 90th percentile grows "
        f"from {first['p90_m']:.2f} m to {last['p90_m']:.2f} m; a calibrated isotropic normal would put 39 % of the "
        f"errors within s and 86 % within 2 s, the forecast puts {100 * first['inside_1sigma']:.0f} % and "
        f"{100 * first['inside_2sigma']:.0f} % at the first look-ahead (wider than the errors: most walkers go "
        f"straight) and {100 * last['inside_1sigma']:.0f} % and {100 * last['inside_2sigma']:.0f} % at the last "
        "(a heavier tail: the walkers that turn)."
    )
    return block(t, reading, "The cv predictor's check on held-out seeds:"), f"{t}\n\n{reading}"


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
    blocks, snippets = protocol_blocks(data)
    for name, make in (("crowd-patrol", patrol_block), ("crowd-timing", timing_block),
                       ("crowd-calibration", calibration_block)):  # fmt: skip
        b, snippet = make(data)
        blocks.append(b)
        snippets[name] = snippet
    instance, seed = study.FIGURE_CASE
    blocks.append(
        f"Figure ({FIGURE}): osqp-gpi on blind 8, seed {ctx.pick(seed, 0)}, without the shield and with it: the "
        "pedestrians' paths (purple), the discs of the contacts where they began, the robot's path."
    )
    solvers = ",".join(study.SOLVERS)
    commands = (
        f"python -m lab results --parts crowd --workers {ctx.workers}{' --quick' if ctx.quick else ''}",
        f"python -m lab.benchmarks.crowd --cases report --workers {ctx.workers}",
        f"mpc-track suite --families crowd --instances 6 --seeds 10 --solvers {quote(solvers)}",
    )
    return PartOutput(blocks=tuple(blocks), commands=commands, figures=(ctx.folder / FIGURE,), snippets=snippets)


PART = Part(
    name="crowd",
    title="The moving world: pedestrians and scheduled movers",
    compute=compute,
    render=render,
    summary="T-MPC++'s protocol (4 / 8 / 12 pedestrians, reactive and blind) for six solvers, the patrol family's "
    "movers, step time against the number of agents, the cv predictor on held-out seeds",
    offers=("crowd-protocol", "crowd-cost", "crowd-patrol", "crowd-timing", "crowd-calibration"),
)
