"""The environment's frames: the scene of :mod:`mpc.plots` with the robot, its trail, the reference's next points and
the moving agents (their discs where they are now).

The static scene (workspace, discs with their margin, the reference path) is drawn once on an Agg canvas; each
frame blits the moving artists into it and reads the pixels (``rgb_array``).  ``human`` shows the same frames
in a pyplot window, which needs an interactive matplotlib backend.
"""

from __future__ import annotations

import os
import sys
from typing import Any

import numpy as np

from ..animate import agent_artists, pose_artists, robot_triangle
from ..errors import OptionError
from ..plots import draw_scene, new_figure
from ..scenario import Scenario
from ..simulate import Plant

ROBOT_SIZE = 0.18  # m, the robot triangle's length (as the animation's)


#: matplotlib's backends that draw to files or memory only
FILE_BACKENDS = frozenset({"agg", "cairo", "pdf", "pgf", "ps", "svg", "template"})


def has_display() -> bool:
    """Whether a window can be shown: a display on Linux (``DISPLAY`` or ``WAYLAND_DISPLAY``), and matplotlib's
    backend one that draws to a screen (asked only where a display exists)."""
    if sys.platform.startswith("linux") and not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
        return False
    import matplotlib

    return matplotlib.get_backend().lower() not in FILE_BACKENDS


def check_display() -> None:
    """Refuse ``render_mode="human"`` without a display (:func:`has_display`): one :class:`OptionError`."""
    if not has_display():
        raise OptionError(
            "Tracking-v0: render_mode='human' needs a display (and an interactive matplotlib backend such as "
            "TkAgg or QtAgg); use render_mode='rgb_array' here"
        )


class Renderer:
    """Frames of a :class:`~mpc.simulate.Plant` on its scenario's scene.

    Parameters
    ----------
    scenario : Scenario
        The scene.
    plant : Plant
        The run whose current state is drawn.
    human : bool
        Also show each frame in a pyplot window.
    dpi : int
        The frame's resolution (5 x 5 inches).
    """

    def __init__(self, scenario: Scenario, plant: Plant, human: bool = False, dpi: int = 80):
        self.scenario, self.plant, self.human = scenario, plant, human
        fig = new_figure(figsize=(5.0, 5.0), dpi=dpi)
        ax = fig.subplots()
        period = int(getattr(scenario.reference, "period_steps", 0) or scenario.steps)
        draw_scene(ax, scenario, min(period, scenario.steps))
        (self._trail,) = ax.plot([], [], color="tab:blue", lw=1.2, label="robot", animated=True)
        (self._ahead,) = ax.plot([], [], ".", color="tab:green", ms=4, label="next reference points", animated=True)
        (self._ref,) = ax.plot([], [], "o", color="0.3", ms=5, label="reference now", animated=True)
        self._robot, self._status = pose_artists(ax, plant.state, ROBOT_SIZE)
        world = plant.world
        self._agents = agent_artists(ax, world.radii, world.scheduled) if world is not None else []
        ax.set_title(scenario.name, fontsize=9)
        ax.legend(loc="upper right", fontsize=7)
        fig.tight_layout()
        fig.canvas.draw()
        self.fig, self.ax = fig, ax
        self._background = fig.canvas.copy_from_bbox(fig.bbox)
        self._window: Any = None

    def frame(self, ahead: int) -> np.ndarray:
        """The current step's frame, ``(h, w, 3)`` uint8, with the reference's next ``ahead`` points."""
        p, sc = self.plant, self.scenario
        k = p.k
        X = p.states[: k + 1]
        self._trail.set_data(X[:, 0], X[:, 1])
        self._robot.set_xy(robot_triangle(X[-1], ROBOT_SIZE))
        r = p.references[k]
        self._ref.set_data([r[0]], [r[1]])
        nxt = sc.reference_at(np.arange(k + 1, k + 1 + ahead))
        self._ahead.set_data(nxt[:, 0], nxt[:, 1])
        hit = float(sc.clearance(X[-1, :2])) < 0
        self._status.set_text(
            f"t = {k * sc.dt:5.1f} s, ||p - r|| = {np.linalg.norm(X[-1, :2] - r[:2]):.3f} m"
            + ("  [collision]" if hit else "")
        )
        snap = p.snapshot()
        if snap is not None:
            for patch, centre in zip(self._agents, snap.positions, strict=True):
                patch.set_center(centre)
        canvas = self.fig.canvas
        canvas.restore_region(self._background)
        for artist in (self._trail, self._ahead, self._ref, *self._agents, self._robot, self._status):
            self.ax.draw_artist(artist)
        image = np.asarray(canvas.buffer_rgba())[..., :3].copy()
        if self.human:
            self._show(image)
        return image

    def _show(self, image: np.ndarray) -> None:
        import matplotlib.pyplot as plt

        if self._window is None or not plt.fignum_exists(self._window[0].number):
            fig = plt.figure(f"mpc-track: {self.scenario.name}")
            ax = fig.add_axes((0, 0, 1, 1))
            ax.set_axis_off()
            self._window = (fig, ax.imshow(image))
        else:
            self._window[1].set_data(image)
        plt.pause(max(1e-3, self.scenario.dt / 4))

    def close(self) -> None:
        """Close the window, where one is open."""
        if self._window is not None:
            import matplotlib.pyplot as plt

            plt.close(self._window[0])
            self._window = None
