"""The results page's ``warehouse`` part: the GPI policy at the size of a floor, and the guided controllers on it.

``compute(ctx)`` runs the studies of :mod:`lab.studies.dp_scale` (every solve in a fresh process, its
own peak memory): solve time and peak memory against the workspace's size (the default Lissajous and its discs
scaled to +-3 .. +-50 m, 240 steps) and against the number of stages (the warehouse tour cut to 100, 400 and
2,000 steps), the warehouse's policy and the shield's failure probability on it, and ``osqp-gpi`` with and
without ``shield=dp`` on the tour and on the default scenario, seed by seed alternately.  ``render(data, ctx)``
writes the tables, each with a reading generated from its numbers, and the figure of time and memory against
stages and workspace size.  ``ctx.quick`` runs a small version (two squares of 40 steps, stages of 20 and 80,
the tour cut to 60 steps, one seed) in well under a minute.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from ..results.core import Context, Data, Part, PartOutput, block, table
from ..studies import dp_scale as bench

QUICK = {"scales": (1.0, 4.0), "square_steps": 40, "stages": (20, 80), "tour_steps": 60, "seeds": 1}
FULL = {"scales": (1.0, 4.0, 10.0, 50.0 / 3.0), "square_steps": 240, "stages": (100, 400, 2000), "seeds": 5}
#: the guided QP with and without the shield; ``gpi`` itself beside them shows the DP's own share of a step
SOLVERS = ("osqp-gpi", "osqp-gpi[shield=dp]", "gpi")
FIGURE = "dp_scale.png"
TARGETS = {"solve_s": 60.0, "peak_gib": 3.0, "square_growth": 0.20, "step_ratio": 1.3}


def compute(ctx: Context) -> Data:
    """Run the studies (``ctx.quick``: the small version) and draw the figure; JSON-able data for :func:`render`."""
    s: dict[str, Any] = QUICK if ctx.quick else FULL
    tour = s.get("tour_steps")
    data = {
        "settings": {k: list(v) if isinstance(v, tuple) else v for k, v in s.items()},
        "squares": bench.squares(s["scales"], s["square_steps"]),
        "stages": bench.stages(s["stages"]),
        "warehouse": bench.warehouse_tables(tour),
        "runs": bench.closed_loop(SOLVERS, range(s["seeds"]), tour),
    }
    _figure(data, ctx.folder)
    return data


def _total(r: dict[str, Any]) -> float:
    return float(r["build_s"] + r["solve_s"])


def _squares_block(rows: list[dict[str, Any]], steps: int) -> str:
    base = rows[0]["peak_memory_mb"]
    t = table(
        ["square", "discs", "states", "build + solve [s]", "peak [MiB]", "peak / smallest's"],
        [[f"+-{r['half_width_m']:.0f} m", r["discs"], f"{r['states']:,}", f"{_total(r):.2f}",
          f"{r['peak_memory_mb']:.0f}", f"{r['peak_memory_mb'] / base:.3f}"] for r in rows],
    )  # fmt: skip
    a, b = rows[0], rows[-1]
    growth = b["peak_memory_mb"] / a["peak_memory_mb"] - 1.0
    area = (b["half_width_m"] / a["half_width_m"]) ** 2
    verdict = "within" if growth <= TARGETS["square_growth"] else "above"
    reading = (
        f"From the +-{a['half_width_m']:.0f} m square to the +-{b['half_width_m']:.0f} m one ({area:.0f} times the "
        f"area, the same {a['states']:,} states) the peak memory goes from {a['peak_memory_mb']:.0f} to "
        f"{b['peak_memory_mb']:.0f} MiB ({100 * growth:+.1f} %, {verdict} the 20 % the design allows) and build + "
        f"solve from {_total(a):.2f} to {_total(b):.2f} s: the collision term is evaluated where the mean next "
        f"positions land, so neither grows with the workspace."
    )
    return block(t, reading, f"Against the workspace's size ({steps} steps, one backward sweep, a fresh process each):")


def _stages_block(rows: list[dict[str, Any]]) -> str:
    t = table(
        ["stages", "states", "build + solve [s]", "peak [MiB]", "MiB per million states"],
        [[r["stages"], f"{r['states']:,}", f"{_total(r):.2f}", f"{r['peak_memory_mb']:.0f}",
          f"{r['mib_per_mstate']:.1f}"] for r in rows],
    )  # fmt: skip
    a, b = rows[0], rows[-1]
    bps = b.get("bytes_per_state", float("nan"))
    per_stage = (_total(b) - _total(a)) / max(b["stages"] - a["stages"], 1)
    reading = (
        f"From {a['stages']} to {b['stages']} stages ({b['states'] / a['states']:.0f} times the states) the peak goes "
        f"from {a['peak_memory_mb']:.0f} to {b['peak_memory_mb']:.0f} MiB: {bps:.2f} bytes for each further state "
        f"(the float32 value and the uint8 control, 5 bytes, stream out of the backward sweep; nothing else grows), "
        f"and each stage costs {1000 * per_stage:.1f} ms."
    )
    return block(t, reading, "Against the number of stages (the warehouse tour cut; a fresh process each):")


def _warehouse_block(w: dict[str, Any]) -> str:
    p, r = w["policy"], w["risk"]
    pol_s, risk_s = _total(p), float(r["build_s"] + r["solve_s"])
    t = table(
        ["table", "states", "build + solve [s]", "peak [MiB]", "sweeps", "bound"],
        [["policy (value, greedy control)", f"{p['states']:,}", f"{pol_s:.1f}", f"{p['peak_memory_mb']:.0f}", 1,
          "0 (exact)"],
         ["shield's F (H = 20)", f"{p['states']:,}", f"{risk_s:.1f}", f"{r['peak_memory_mb']:.0f}", r["sweeps"],
          f"{r['error_bound']:.1g}"]],
    )  # fmt: skip
    peak = max(p["peak_memory_mb"], r["peak_memory_mb"]) / 1024
    ok = pol_s <= TARGETS["solve_s"] and peak <= TARGETS["peak_gib"] and risk_s <= pol_s + TARGETS["solve_s"]
    reading = (
        f"The {w['scenario']} tour ({w['steps']} steps, {w['discs']} discs on a 100 m floor): the policy in "
        f"{pol_s:.1f} s and {p['peak_memory_mb']:.0f} MiB, the shield's failure probability in {risk_s:.1f} s more "
        f"({r['peak_memory_mb']:.0f} MiB); {'inside' if ok else 'outside'} the 60 s and 3 GiB the design asks."
    )
    return block(t, reading, "The warehouse (one process for the policy, another for F):")


def _runs_block(runs: dict[str, Any]) -> str:
    rows, ratios, medians = [], {}, {}
    for solver, cases in runs.items():
        med = medians[solver] = {name: float(np.median([r["median_ms"] for r in rs])) for name, rs in cases.items()}
        ratios[solver] = med["warehouse"] / med["default"]
        for name, rs in cases.items():
            hit = sum(r["collisions"] > 0 for r in rs)
            rows.append([
                f"`{solver}`", name, f"{sum(r['collisions'] for r in rs)} ({hit} runs)",
                f"{med[name]:.3f}", f"{np.median([r['p95_ms'] for r in rs]):.3f}",
                f"{np.mean([r['rms'] for r in rs]):.3f}", f"{min(r['min_clearance'] for r in rs):.3f}",
                f"{med[name] / med['default']:.2f}x",
            ])  # fmt: skip
    t = table(
        ["solver", "scenario", "collisions", "step median [ms]", "p95 [ms]", "RMS [m]", "min clearance [m]",
         "median / default's"], rows,
    )  # fmt: skip
    seeds = len(next(iter(next(iter(runs.values())).values())))
    hits = {k: sum(r["collisions"] for r in cases["warehouse"]) for k, cases in runs.items()}
    guided = [k for k in runs if k != "gpi"]
    reading = (
        f"On {seeds} seed(s) the guided controllers run the whole tour with "
        + ", ".join(f"{hits[k]} collisions ({k})" for k in guided)
        + "; their step median on the warehouse is "
        + ", ".join(f"{ratios[k]:.2f}x ({k})" for k in guided)
        + " the default scenario's, side by side"
        + (f", and GPI's own look-ahead's {ratios['gpi']:.2f}x" if "gpi" in ratios else "")
    )
    plain, shielded = "osqp-gpi", "osqp-gpi[shield=dp]"
    if plain in medians and shielded in medians:
        extra = {n: medians[shielded][n] - medians[plain][n] for n in medians[plain]}
        from mpc.controllers.qp.options import ConvexOptions

        slots = ConvexOptions().disc_slots
        reading += (
            f". With the shield the step differs by {extra['warehouse']:+.2f} ms on the tour ({extra['default']:+.2f} "
            f"ms on the default scenario); the QP holds {slots} disc rows a stage on the tour, each stage's nearest "
            "of the 50 discs (both discs on the default scenario), and takes the rest"
        )
    reading += "."
    return block(t, reading, "The guided controllers on the tour and on the default scenario (seeds alternately):")


def _figure(data: dict[str, Any], folder: Path) -> Path:
    from mpc.plots import new_figure

    fig = new_figure(figsize=(10, 4))
    (ax1, ax2) = fig.subplots(1, 2)
    for ax, rows, key, label in (
        (ax1, data["squares"], "half_width_m", "workspace half width [m]"),
        (ax2, data["stages"], "stages", "stages"),
    ):
        x = [r[key] for r in rows]
        ax.plot(x, [_total(r) for r in rows], "o-", color="tab:blue")
        ax.set_xscale("log")
        ax.minorticks_off()
        ax.set_xticks(x, [f"{v:g}" for v in x])
        ax.set_xlabel(label)
        ax.set_ylabel("build + solve [s]", color="tab:blue")
        twin = ax.twinx()
        twin.plot(x, [r["peak_memory_mb"] for r in rows], "s--", color="tab:red")
        twin.set_ylabel("peak memory [MiB]", color="tab:red")
        twin.set_ylim(bottom=0)
        ax.set_ylim(bottom=0)
    ax1.set_title("against the workspace's size")
    ax2.set_title("against the stages (warehouse tour)")
    fig.tight_layout()
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / FIGURE
    fig.savefig(path, dpi=110)
    return path


def render(data: Data, ctx: Context) -> PartOutput:
    """The part's tables (each with its reading), its figure and the commands that reproduce it."""
    s = data["settings"]
    cmd = "python -m lab.benchmarks.dp_scale"
    tour = f" --steps {s['tour_steps']}" if s.get("tour_steps") else ""
    scales = ",".join(f"{x:g}" for x in s["scales"])
    blocks = (
        _squares_block(data["squares"], s["square_steps"]),
        _stages_block(data["stages"]),
        _warehouse_block(data["warehouse"]),
        _runs_block(data["runs"]),
    )
    snippets = {"dp-scale": "\n\n".join(blocks[:3]), "dp-scale-runs": blocks[3]}
    return PartOutput(
        blocks=blocks,
        commands=(
            f"{cmd} squares --steps {s['square_steps']} --scales {scales}",
            f"{cmd} stages --stages {','.join(map(str, s['stages']))}",
            f"{cmd} warehouse{tour}",
            f"{cmd} runs --seeds {s['seeds']}{tour}",
        ),
        figures=(ctx.folder / FIGURE,),
        snippets=snippets,
    )


PART = Part(
    name="warehouse",
    title="The DP at the size of a floor",
    compute=compute,
    render=render,
    summary="the GPI solve's time and peak memory against the workspace's size and the stages, the warehouse's "
    "policy and shield table, osqp-gpi on its 2,000-step tour",
    offers=("dp-scale", "dp-scale-runs"),
)
