"""Writing comparisons and sweeps: the JSON, markdown and CSV tables and the figures.

Every file is written atomically (:func:`mpc.io.atomic_write`).  The functions take
plain data (runs by label, aggregates by label as :func:`mpc.experiments.compare.aggregate`
makes them), so this module depends on nothing above it.

Figures (:func:`write_figures`): the trajectories over the obstacles, the position
error ``||p_k - r_k||`` over time (mean over seeds, band min..max), the step times
per solver (box: quartiles, whiskers: 5th..95th percentile, log scale) and the
trade-off of mean closed-loop cost against median step time.  :func:`write_heatmap`
draws matrices over a two-axis grid.
"""

from __future__ import annotations

import csv
import io
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from ..io import atomic_write, atomic_write_text, to_json
from ..metrics import position_errors
from ..simulate import RunResult

if TYPE_CHECKING:
    from matplotlib.figure import Figure

    from ..oracle import OracleResult


# ----------------------------------------------------------------------------- tables
def seed_text(seeds: Sequence[int]) -> str:
    """``10..29`` for a run of consecutive seeds, else the list."""
    s = list(seeds)
    if len(s) > 2 and s == list(range(s[0], s[0] + len(s))):
        return f"{s[0]}..{s[-1]}"
    return ", ".join(map(str, s))


def markdown_table(
    solvers: Mapping[str, Mapping[str, Any]], seeds: Sequence[int], noise: bool, oracle: OracleResult | None = None
) -> str:
    """One row per variant: mean ± std over seeds, totals of collisions and failures, pooled step times."""
    params = list(dict.fromkeys(k for a in solvers.values() for k in a["params"]))
    ratio = any(a["oracle_ratio"] is not None for a in solvers.values())
    head = (
        ["solver", *params, "runs", "final_error", "RMS pos. [m]", "closed-loop cost"]
        + (["cost / oracle"] if ratio else [])
        + ["collisions", "failures", "step median [ms]", "step p95 [ms]"]
    )
    agents = any("agents" in a for a in solvers.values())
    if agents:
        head += AGENT_HEAD
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for a in solvers.values():
        cells = (
            [a["solver"] if params else a["label"]]  # a sweep's label is its grid values, in their own columns
            + [f"{a['params'].get(k, '')}" for k in params]
            + [str(a["runs"]), _pm(a, "final_error", ".2f"), _pm(a, "rms_position_error", ".4f")]
            + [_pm(a, "closed_loop_cost", ".1f")]
            + ([f"{a['oracle_ratio']:.4f}" if a["oracle_ratio"] is not None else ""] if ratio else [])
            + [
                f"{a['collisions']['total']}",
                f"{a['solver_failures']['total']}",
                f"{a['step_time_ms']['median']:.3f}",
                f"{a['step_time_ms']['p95']:.3f}",
            ]
            + (agent_cells(a.get("agents", {})) if agents else [])
        )
        lines.append("| " + " | ".join(cells) + " |")
    runs = f"{len(seeds)} seed{'s' if len(seeds) > 1 else ''} ({seed_text(seeds)})"
    note = [
        "",
        f"{'no noise' if not noise else runs}; mean ± std over seeds; collisions and failures "
        f"are totals over all runs; step times pooled over all steps.",
    ]
    if agents:
        note.append(
            "Agents: runs that touched an agent (on the continuous motion), contact episodes begun while the robot "
            "moved (v > 0.05 m/s) per run, the least gap to an agent's edge, and the closed-loop cost over the "
            "same seeds' runs without the agents."
        )
    if oracle is not None:
        note.append(
            f"Oracle (whole-run optimum, IPOPT {oracle.status}): closed-loop cost {oracle.cost:.2f}, "
            f"RMS {oracle.result.metrics['rms_position_error']:.4f} m."
        )
    return "\n".join(lines + note) + "\n"


#: the columns a table among moving agents adds (:func:`agent_cells`)
AGENT_HEAD = ["agent collision (runs)", "moving contacts / run", "least agent gap [m]", "cost / agent-free"]


def agent_cells(a: Mapping[str, Any]) -> list[str]:
    """The :data:`AGENT_HEAD` cells of an aggregate's ``agents`` figures (empty cells where none)."""
    if not a:
        return [""] * len(AGENT_HEAD)
    ratio = a.get("cost_vs_agent_free")
    return [
        str(a["runs_with_agent_collision"]),
        f"{a['agent_contacts_moving_per_run']:.2f}",
        f"{a['min_agent_distance']:.3f}",
        f"{ratio:.3f}" if ratio is not None else "",
    ]


def _pm(agg: Mapping[str, Any], key: str, fmt: str) -> str:
    return f"{agg[key]['mean']:{fmt}} ± {agg[key]['std']:{fmt}}"


def csv_table(rows: Sequence[Mapping[str, Any]]) -> str:
    """The rows as CSV; the columns are every key of any row, in first-seen order (None: empty)."""
    cols = list(dict.fromkeys(k for r in rows for k in r))
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=cols, lineterminator="\n")
    w.writeheader()
    w.writerows({k: ("" if r.get(k) is None else r.get(k)) for k in cols} for r in rows)
    return buf.getvalue()


def write_tables(out: Path, kind: str, data: Mapping[str, Any], markdown: str, csv_text: str) -> dict[str, Path]:
    """``KIND.json``, ``KIND.md`` and ``KIND.csv`` in ``out``."""
    return {
        "json": atomic_write_text(out / f"{kind}.json", to_json(data)),
        "md": atomic_write_text(out / f"{kind}.md", markdown),
        "csv": atomic_write_text(out / f"{kind}.csv", csv_text),
    }


# ----------------------------------------------------------------------------- figures
def save_figure(fig: Figure, path: Path) -> Path:
    """``fig`` as a PNG at ``path``, atomically."""
    return atomic_write(path, lambda p: fig.savefig(p, format="png", dpi=110))


def write_figures(
    runs: Mapping[str, Sequence[RunResult]],
    solvers: Mapping[str, Mapping[str, Any]],
    out: Path,
    title: str,
    oracle_cost: float | None = None,
) -> dict[str, Path]:
    """Trajectories (titled ``title``), position error over time, step times (log), cost vs step time."""
    from matplotlib import colormaps

    from ..plots import draw_run, draw_scene, new_figure

    labels = list(runs)
    palette = colormaps["tab10"]
    colors = {lab: palette(i % 10) for i, lab in enumerate(labels)}
    first = runs[labels[0]][0]
    files = {}

    fig = new_figure(figsize=(6.4, 6.4))
    ax = fig.subplots()
    draw_scene(ax, first.scenario, first.steps)
    for lab in labels:
        for i, run in enumerate(runs[lab]):
            draw_run(ax, run, color=colors[lab], label=lab if i == 0 else "_", headings=False)
    for line in ax.lines[1:]:
        line.set_alpha(0.6)
    handles, names = ax.get_legend_handles_labels()
    keep = dict(zip(names, handles, strict=True))  # one entry per label (fallback/collision markers repeat per run)
    ax.legend(keep.values(), keep.keys(), loc="upper right", fontsize=7)
    ax.set_title(title, fontsize=9)
    fig.tight_layout()
    files["trajectories"] = save_figure(fig, out / "trajectories.png")

    fig = new_figure(figsize=(8, 4))
    ax = fig.subplots()
    for lab in labels:
        err = np.array([position_errors(r.states, r.references) for r in runs[lab]])
        t = np.arange(err.shape[1]) * first.scenario.dt
        ax.plot(t, err.mean(axis=0), color=colors[lab], lw=1.2, label=lab)
        if len(err) > 1:
            ax.fill_between(t, err.min(axis=0), err.max(axis=0), color=colors[lab], alpha=0.15, lw=0)
    ax.set_xlabel("t [s]")
    ax.set_ylabel("||p - r|| [m]")
    ax.set_title("position error: mean over seeds, band = min..max", fontsize=9)
    ax.legend(fontsize=7)
    fig.tight_layout()
    files["position_error"] = save_figure(fig, out / "position_error.png")

    fig = new_figure(figsize=(max(5.0, 1.1 * len(labels) + 2), 4))
    ax = fig.subplots()
    times = [np.maximum(np.concatenate([r.step_ms for r in runs[lab]]), 1e-4) for lab in labels]
    ax.boxplot(times, whis=(5, 95), showfliers=True, flierprops={"markersize": 2, "alpha": 0.3})
    ax.set_xticks(range(1, len(labels) + 1), labels, rotation=20 if len(labels) > 4 else 0, fontsize=8)
    ax.set_yscale("log")
    ax.set_ylabel("step time [ms]")
    ax.set_title("step time per solver (box: quartiles, whiskers: 5th..95th percentile)", fontsize=9)
    fig.tight_layout()
    files["step_times"] = save_figure(fig, out / "step_times.png")

    fig = new_figure(figsize=(6, 4.5))
    ax = fig.subplots()
    for lab, a in solvers.items():
        c, ms = a["closed_loop_cost"], a["step_time_ms"]["median"]
        ax.errorbar(ms, c["mean"], yerr=c["std"], fmt="o", color=colors[lab], capsize=3)
        ax.annotate(lab, (ms, c["mean"]), textcoords="offset points", xytext=(5, 5), fontsize=8)
    if oracle_cost is not None:
        ax.axhline(oracle_cost, color="0.4", ls="--", lw=1, label="oracle (whole-run optimum)")
        ax.legend(fontsize=7)
    ax.set_xscale("log")
    ax.set_xlabel("median step time [ms]")
    ax.set_ylabel("closed-loop cost (mean ± std)")
    ax.set_title("cost vs computation", fontsize=9)
    fig.tight_layout()
    files["tradeoff"] = save_figure(fig, out / "tradeoff.png")
    return files


def write_heatmap(
    axes: tuple[tuple[str, Sequence[Any]], tuple[str, Sequence[Any]]],
    panels: Sequence[tuple[str, np.ndarray]],
    title: str,
    path: Path,
) -> Path:
    """One annotated heatmap per ``(panel title, matrix)``; rows are the first axis's values, columns the second's."""
    from ..plots import new_figure

    (ka, va), (kb, vb) = axes
    fig = new_figure(figsize=(4.2 * len(panels), 0.5 * len(va) + 2.8))
    for ax, (name, m) in zip(fig.subplots(1, len(panels), squeeze=False)[0], panels, strict=True):
        im = ax.imshow(m, cmap="viridis_r", aspect="auto")
        ax.set_xticks(range(len(vb)), [str(v) for v in vb])
        ax.set_yticks(range(len(va)), [str(v) for v in va])
        ax.set_xlabel(kb)
        ax.set_ylabel(ka)
        ax.set_title(name, fontsize=9)
        mid = np.nanmean(m)
        for (i, j), val in np.ndenumerate(m):
            ax.text(j, i, f"{val:.3g}", ha="center", va="center", fontsize=8, color="w" if val > mid else "k")
        fig.colorbar(im, ax=ax, shrink=0.8)
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    return save_figure(fig, path)
