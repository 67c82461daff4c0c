"""The course's proportional controller: drive at the reference, turn to its heading.

    v = clip(0.55 ||p - r||),   w = clip(1.0 wrap(alpha - theta))

It ignores obstacles; it is the floor every MPC should beat.
"""
from __future__ import annotations

import numpy as np

from ..geometry import wrap_angle
from .base import Controller, Decision


class ProportionalController(Controller):
    name = "baseline"
    options = {"k_v": 0.55, "k_w": 1.0}

    def solve(self, k: int, x: np.ndarray) -> Decision:
        r = self.scenario.reference_at(k)
        v = self.settings["k_v"] * np.linalg.norm(x[:2] - r[:2])
        w = self.settings["k_w"] * wrap_angle(r[2] - x[2])
        return Decision(u=np.clip([v, w], self.u_min, self.u_max))
