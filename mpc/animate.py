"""Animate a run as a GIF (matplotlib's Pillow writer; no ffmpeg).

Each frame shows the scene (workspace, obstacles with their safety margin, the
reference path), the robot's trail and pose, the current reference point and,
for MPC solvers (runs simulated with ``record_plans=True``), the predicted plan, and for a guided MPC
the guide's plan beside it (dashed).  Among moving agents it shows each agent's disc where it is (scheduled movers
orange, pedestrians purple) and, where plans are recorded, their forecast's centres at the plan's stages (the
default ``cv`` predictor on the agents as measured at that step; a scheduled mover's known future).
:func:`still_frame` writes one such frame as a PNG.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.animation import PillowWriter
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.patches import Circle, Polygon
from PIL import Image

from .io import atomic_write
from .plots import MOVER_COLOR, PEDESTRIAN_COLOR, AggFigure, draw_scene, new_figure
from .simulate import RunResult

MAX_FRAMES = 120


@dataclass(frozen=True)
class AnimationSettings:
    fps: int = 10
    every: int | None = None  # draw every n-th step; None: enough to stay within MAX_FRAMES frames
    dpi: int = 80
    robot_size: float = 0.18  # m, length of the robot triangle


def robot_triangle(x: np.ndarray, size: float) -> np.ndarray:
    """Vertices of a triangle at ``(px, py)`` pointing along ``theta``."""
    c, s = np.cos(x[2]), np.sin(x[2])
    local = size * np.array([[0.6, 0.0], [-0.4, 0.35], [-0.4, -0.35]])
    return x[:2] + local @ np.array([[c, s], [-s, c]])


def pose_artists(ax, x0: np.ndarray, size: float) -> tuple[Polygon, Any]:
    """The robot's triangle at ``x0`` and the status text in the top-left corner, both animated (blitted per frame)."""
    robot = Polygon(robot_triangle(x0, size), closed=True, color="tab:blue", animated=True)
    ax.add_patch(robot)
    status = ax.text(
        0.02,
        0.98,
        "",
        transform=ax.transAxes,
        ha="left",
        va="top",
        fontsize=8,
        animated=True,
        bbox={"facecolor": "white", "alpha": 0.8, "lw": 0},
    )
    return robot, status


def agent_artists(ax, radii: np.ndarray, scheduled: np.ndarray) -> list[Circle]:
    """One animated disc per agent (movers orange, pedestrians purple), placed off the axes until a frame moves it."""
    out = []
    for i, (r, mover) in enumerate(zip(radii, scheduled, strict=True)):
        color = MOVER_COLOR if mover else PEDESTRIAN_COLOR
        first = i == 0 or (mover != scheduled[i - 1])
        label = ("scheduled mover" if mover else "pedestrian") if first else "_"
        patch = Circle((1e9, 1e9), float(r), color=color, alpha=0.45, lw=0, animated=True, label=label)
        ax.add_patch(patch)
        out.append(patch)
    return out


def agent_forecasts(result: RunResult) -> list[np.ndarray | None]:
    """Per step, the agents' forecast centres at the plan's stages ``(n, T+1, 2)`` (``cv`` on the recorded snapshot),
    where the step recorded a plan; else None."""
    from .agents.predict import ConstantVelocity

    track, sc = result.agents, result.scenario
    plans = result.plans if len(result.plans) == result.steps else []
    if track is None or not track.n:
        return [None] * result.steps
    cv = ConstantVelocity()
    out: list[np.ndarray | None] = []
    for k in range(result.steps):
        plan = plans[k] if k < len(plans) else None
        if plan is None:
            out.append(None)
            continue
        snap = track.snapshot(k, sc.agents, sc.dt)
        out.append(cv.predict(snap, len(plan) - 1, sc.dt).stages)
    return out


def _joined(paths: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Polylines ``(n, m, 2)`` as one line's ``x, y`` with NaN between them."""
    gap = np.full((len(paths), 1, 2), np.nan)
    xy = np.concatenate([paths, gap], axis=1).reshape(-1, 2)
    return xy[:, 0], xy[:, 1]


def animate_run(
    result: RunResult,
    path: str | Path,
    settings: AnimationSettings = AnimationSettings(),
    *,
    fps: int | None = None,
    every: int | None = None,
) -> Path:
    """Write ``result`` as an animated GIF to ``path`` (atomically); returns the path.

    ``fps`` and ``every`` override ``settings`` (frames per second; draw every n-th step).
    The static scene is drawn once; each frame blits only the moving artists into
    the canvas, and a :class:`~matplotlib.animation.PillowWriter` collects the
    canvas (a full redraw per frame would be ~20x slower).
    """
    fps = fps or settings.fps
    every = every or settings.every or max(1, -(-result.steps // MAX_FRAMES))
    if fps < 1 or every < 1:
        raise ValueError(f"fps and every must be >= 1, got fps={fps}, every={every}")
    frames = np.unique(np.append(np.arange(0, result.steps + 1, every), result.steps))
    fig, draw = _frame_drawer(result, settings)

    def write(tmp: Path) -> None:
        gif = tmp.with_name(tmp.name + ".gif")  # Pillow picks the format from the suffix
        writer = _CanvasPillowWriter(fps=fps)
        try:
            with writer.saving(fig, gif, dpi=settings.dpi):
                for k in frames:
                    draw(int(k))
                    writer.grab_frame()
            os.replace(gif, tmp)
        finally:
            gif.unlink(missing_ok=True)

    return atomic_write(Path(path), write)


def still_frame(
    result: RunResult,
    path: str | Path,
    step: int | None = None,
    settings: AnimationSettings = AnimationSettings(dpi=110),
) -> Path:
    """One frame of the animation (default: the middle step) as a PNG, e.g. for a README."""
    step = result.steps // 2 if step is None else int(step)
    if not 0 <= step <= result.steps:
        raise ValueError(f"step must be in 0..{result.steps}, got {step}")
    fig, draw = _frame_drawer(result, settings)
    draw(step)
    return atomic_write(Path(path), lambda p: _canvas_image(fig.canvas).save(p, format="PNG"))


def _canvas_image(canvas: FigureCanvasAgg) -> Image.Image:
    w, h = canvas.get_width_height(physical=True)
    return Image.frombuffer("RGBA", (w, h), bytes(canvas.buffer_rgba()), "raw", "RGBA", 0, 1).convert("RGB")


def _frame_drawer(result: RunResult, settings: AnimationSettings) -> tuple[AggFigure, Callable[[int], None]]:
    """The figure with its static scene drawn once, and ``draw(k)`` that blits step ``k``'s moving artists."""
    X, R, sc = result.states, result.references, result.scenario
    plans = result.plans if len(result.plans) == result.steps else []
    has_plans = any(p is not None for p in plans)
    guides = result.guide_plans if len(result.guide_plans) == result.steps else []
    has_guides = any(p is not None for p in guides)

    fig = new_figure(figsize=(5.5, 5.5), dpi=settings.dpi)
    ax = fig.subplots()
    draw_scene(ax, sc, result.steps)
    (trail,) = ax.plot([], [], color="tab:blue", lw=1.2, label=result.solver, animated=True)
    (plan_line,) = ax.plot(
        [], [], color="tab:green", lw=1.5, marker=".", ms=3, animated=True, label="predicted plan" if has_plans else "_"
    )
    (guide_line,) = ax.plot(
        [], [], color="tab:orange", lw=1.2, ls="--", animated=True, label="guide's plan" if has_guides else "_"
    )
    (ref_dot,) = ax.plot([], [], "o", color="0.3", ms=5, label="reference now", animated=True)
    track = result.agents
    discs = agent_artists(ax, track.radii, track.scheduled) if track is not None else []
    forecasts = agent_forecasts(result) if discs else []
    has_forecasts = any(f is not None for f in forecasts)
    (forecast_line,) = ax.plot(
        [], [], color=PEDESTRIAN_COLOR, lw=0.8, ls=":", marker=".", ms=2, animated=True,
        label="agents' forecast (cv)" if has_forecasts else "_",
    )  # fmt: skip
    robot, status = pose_artists(ax, X[0], settings.robot_size)
    ax.set_title(f"{result.solver}, seed {result.seed}{'' if result.noise else ' (no noise)'}", fontsize=9)
    ax.legend(loc="upper right", fontsize=7)
    fig.tight_layout()
    fig.canvas.draw()
    background = fig.canvas.copy_from_bbox(fig.bbox)
    moving = (trail, guide_line, plan_line, ref_dot, forecast_line, *discs, robot, status)

    def draw(k: int) -> None:
        if track is not None:
            for patch, centre in zip(discs, track.positions[k], strict=True):
                patch.set_center(centre)
            ahead = forecasts[k] if k < len(forecasts) else None
            fx, fy = _joined(ahead) if ahead is not None else (np.zeros(0), np.zeros(0))
            forecast_line.set_data(fx, fy)
        trail.set_data(X[: k + 1, 0], X[: k + 1, 1])
        robot.set_xy(robot_triangle(X[k], settings.robot_size))
        ref_dot.set_data([R[k, 0]], [R[k, 1]])
        plan = plans[k] if k < len(plans) else None
        plan_line.set_data(*(plan[:, :2].T if plan is not None else ([], [])))
        guided = guides[k] if k < len(guides) else None
        guide_line.set_data(*(guided[:, :2].T if guided is not None else ([], [])))
        bad = k < result.steps and not result.ok[k]
        touch = track is not None and 0 < k <= result.steps and bool(track.contact[k - 1].any())
        status.set_text(
            f"t = {k * sc.dt:5.1f} s, ||p - r|| = {np.linalg.norm(X[k, :2] - R[k, :2]):.3f} m"
            + ("  [fallback]" if bad else "")
            + ("  [agent contact]" if touch else "")
        )
        fig.canvas.restore_region(background)
        for artist in moving:
            ax.draw_artist(artist)

    return fig, draw


class _CanvasPillowWriter(PillowWriter):
    """A PillowWriter that takes the canvas as drawn (blitted) instead of redrawing the figure."""

    def grab_frame(self, **savefig_kwargs):
        self._frames.append(_canvas_image(self.fig.canvas))
