"""Figures of runs: the path over the obstacles (with their margin), headings, the reference.

Figures are :class:`matplotlib.figure.Figure` objects on their own Agg canvas, never
pyplot's: drawing to a file neither needs nor changes the backend a notebook or
program has chosen, and nothing is left registered with pyplot afterwards.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.patches import Circle, Rectangle

from .scenario import Scenario
from .simulate import RunResult


class AggFigure(Figure):
    """A :class:`~matplotlib.figure.Figure` whose canvas is Agg (pixels: ``buffer_rgba``, blitting)."""

    canvas: FigureCanvasAgg


def new_figure(**kwargs: Any) -> AggFigure:
    """A figure (``Figure`` keywords: ``figsize``, ``dpi``) drawn by its own Agg canvas."""
    fig = AggFigure(**kwargs)
    FigureCanvasAgg(fig)
    return fig


def draw_scene(ax, scenario: Scenario, reference_steps: int | None = None) -> None:
    """Workspace box, obstacles (solid) with their safety margin (dashed), and the reference path."""
    xmin, xmax, ymin, ymax = scenario.limits.workspace
    ax.add_patch(Rectangle((xmin, ymin), xmax - xmin, ymax - ymin, fill=False, lw=1.5, ec="k"))
    for o in scenario.obstacles:
        ax.add_patch(Circle(o.center, o.radius, color="tab:red", alpha=0.35, lw=0))
        if scenario.safety_margin > 0:
            ax.add_patch(Circle(o.center, o.radius + scenario.safety_margin, fill=False, ls="--", ec="tab:red", lw=1))
    n = reference_steps if reference_steps is not None else scenario.steps
    r = scenario.reference_at(np.arange(n + 1))
    ax.plot(r[:, 0], r[:, 1], color="0.5", lw=1, ls=":", label="reference")
    pad = 0.1
    ax.set_xlim(xmin - pad, xmax + pad)
    ax.set_ylim(ymin - pad, ymax + pad)
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")


def draw_run(ax, result: RunResult, color=None, label: str | None = None, headings: bool = True) -> None:
    X = result.states
    (line,) = ax.plot(X[:, 0], X[:, 1], lw=1.4, color=color, label=label or result.solver)
    if headings:
        idx = np.arange(0, len(X), max(1, len(X) // 60))
        ax.quiver(
            X[idx, 0],
            X[idx, 1],
            np.cos(X[idx, 2]),
            np.sin(X[idx, 2]),
            color=line.get_color(),
            angles="xy",
            scale=30,
            width=0.003,
            alpha=0.8,
        )
    bad = ~result.ok
    if bad.any():
        ax.plot(X[:-1][bad, 0], X[:-1][bad, 1], "x", color="k", ms=5, label=f"{result.solver}: fallback")
    # a safety shield replaced the proposed control (mpc.controllers.shield)
    shielded = result.column("shielded", 0.0) > 0
    if shielded.any():
        ax.plot(
            X[:-1][shielded, 0],
            X[:-1][shielded, 1],
            "s",
            mfc="none",
            mec="tab:green",
            ms=5,
            label=f"{result.solver}: shielded ({int(shielded.sum())} steps)",
        )
    hits = result.scenario.clearance(X[1:, :2]) < 0
    if hits.any():
        ax.plot(X[1:][hits, 0], X[1:][hits, 1], "o", mfc="none", mec="red", ms=7, label=f"{result.solver}: collision")
    switches = class_switches(result)
    if len(switches):
        ax.plot(
            X[switches, 0],
            X[switches, 1],
            "D",
            mfc="none",
            mec="tab:purple",
            ms=6,
            label=f"{result.solver}: candidate class switch",
        )


#: the colours of the moving agents: scheduled movers, pedestrians
MOVER_COLOR, PEDESTRIAN_COLOR = "tab:orange", "tab:purple"
#: a step longer than this (metres) in an agent's record is a respawn, not a walk: its path is broken there
RESPAWN_JUMP = 1.5


def draw_agents(ax, result: RunResult) -> None:
    """The moving agents of a run: each one's path (scheduled movers orange, pedestrians purple, broken where a
    pedestrian respawned), its disc where it was at each contact's first step, and the robot's position on the
    steps that touched an agent (purple crosses)."""
    track = result.agents
    if track is None or not track.n:
        return
    P = track.positions.copy()
    jump = np.linalg.norm(np.diff(P, axis=0), axis=-1) > RESPAWN_JUMP  # (N, n)
    P[1:][jump] = np.nan
    for kind, mask, color in (("scheduled mover", track.scheduled, MOVER_COLOR), ("pedestrian", ~track.scheduled,
                                                                                  PEDESTRIAN_COLOR)):  # fmt: skip
        for j, i in enumerate(np.flatnonzero(mask)):
            ax.plot(P[:, i, 0], P[:, i, 1], color=color, lw=0.7, alpha=0.5, label=f"{kind} path" if j == 0 else "_")
    c = track.contact
    onset = c & ~np.vstack([np.zeros((1, track.n), dtype=bool), c[:-1]])
    for k, i in zip(*np.nonzero(onset), strict=True):
        color = MOVER_COLOR if track.scheduled[i] else PEDESTRIAN_COLOR
        ax.add_patch(Circle(track.positions[k, i], track.radii[i], fill=False, ec=color, lw=1.0, alpha=0.8))
    hits = c.any(axis=1)
    if hits.any():
        X = result.states
        label = f"{result.solver}: agent contact ({int(onset.sum())})"
        ax.plot(X[:-1][hits, 0], X[:-1][hits, 1], "x", color=PEDESTRIAN_COLOR, ms=6, label=label)


def class_switches(result: RunResult) -> np.ndarray:
    """Steps at which the candidate plans' chosen class changed (``candidate_class`` in the step extras)."""
    classes = result.step_extras.get("candidate_class") or []
    last, out = "", []
    for k, c in enumerate(classes):
        if c != "" and last != "" and c != last:
            out.append(k)
        if c != "":
            last = c
    return np.array(out, dtype=int)


def draw_tightened_discs(ax, result: RunResult) -> None:
    """The discs as the chance constraints tightened them at the horizon's end, at the largest margin of the
    run (``margin_T``), where a controller reported margins."""
    margin = result.column("margin_T")
    if not np.isfinite(margin).any():
        return
    worst = float(np.nanmax(margin))
    for i, o in enumerate(result.scenario.obstacles):
        ax.add_patch(
            Circle(
                o.center,
                o.radius + worst,
                fill=False,
                ls=":",
                ec="tab:orange",
                lw=1.2,
                label=f"tightened, largest stage-T margin {worst:.2f} m" if i == 0 else None,
            )
        )


def plot_trajectory(result: RunResult, path: str | Path, format: str | None = None) -> None:
    """One run over its scene, with a metrics caption."""
    fig = new_figure(figsize=(6.4, 6.4))
    ax = fig.subplots()
    draw_scene(ax, result.scenario, result.steps)
    draw_tightened_discs(ax, result)
    draw_agents(ax, result)
    draw_run(ax, result)
    m = result.metrics
    agents = f", agent contacts {m['agent_contacts']} ({m['agent_contacts_moving']} moving)" if result.agents else ""
    ax.set_title(
        f"{result.solver}, seed {result.seed}{'' if result.noise else ' (no noise)'}: "
        f"final_error {m['final_error']:.1f}, RMS {m['rms_position_error']:.3f} m, "
        f"collisions {m['collisions']}{agents}",
        fontsize=9,
    )
    ax.legend(loc="upper right", fontsize=7)
    fig.tight_layout()
    fig.savefig(path, format=format, dpi=110)


def plot_risk_map(
    scenario: Scenario,
    xs: np.ndarray,
    ys: np.ndarray,
    risk: np.ndarray,
    step: int,
    path: str | Path,
    title: str = "",
    levels: tuple[float, ...] = (1e-3, 1e-2, 1e-1),
    format: str | None = None,
) -> None:
    """A failure probability over the workspace: ``risk[i, j]`` at ``(xs[i], ys[j])`` (log colour scale from
    ``1e-6``), the discs and the reference drawn, the reference's point at ``step`` marked with its heading.

    Parameters
    ----------
    scenario : Scenario
        The scene.
    xs, ys : ndarray
        The raster's axes.
    risk : ndarray
        ``(len(xs), len(ys))`` probabilities.
    step : int
        The step the map is for.
    path : str or Path
        The image file.
    title : str
        The figure's title.
    levels : tuple of float
        Contour levels drawn and labelled.
    format : str, optional
        The image format (default: from ``path``'s suffix).
    """
    from matplotlib.colors import LogNorm

    fig = new_figure(figsize=(6.8, 6.0))
    ax = fig.subplots()
    floor = 1e-6
    mesh = ax.pcolormesh(
        xs, ys, np.clip(risk, floor, 1.0).T, norm=LogNorm(vmin=floor, vmax=1.0), cmap="magma_r", shading="nearest"
    )
    cs = ax.contour(xs, ys, risk.T, levels=list(levels), colors="tab:blue", linewidths=0.8)
    ax.clabel(cs, fmt="%g", fontsize=7)
    fig.colorbar(mesh, ax=ax, label="least failure probability F*", shrink=0.85)
    draw_scene(ax, scenario, int(getattr(scenario.reference, "period_steps", 0) or scenario.steps))
    r = scenario.reference_at(step)
    ax.quiver([r[0]], [r[1]], [np.cos(r[2])], [np.sin(r[2])], color="tab:green", angles="xy", scale=12, width=0.006)
    ax.plot([r[0]], [r[1]], "o", color="tab:green", ms=5, label=f"reference at step {step}")
    ax.legend(loc="upper right", fontsize=7)
    ax.set_title(title, fontsize=9)
    fig.tight_layout()
    fig.savefig(path, format=format, dpi=110)
