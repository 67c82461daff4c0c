"""The course's proportional controller: drive at the reference, turn to its heading.

    v = clip(k_v ||p - r||),   w = clip(k_w wrap(alpha - theta))

It ignores obstacles; it is the floor every MPC should beat.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from ..geometry import wrap_angle
from ..options import option
from .base import Controller, Decision
from .shield import ShieldOptions


@dataclass(frozen=True)
class BaselineOptions(ShieldOptions):
    """Options of :class:`ProportionalController`."""

    GROUP: ClassVar[str] = "proportional controller"

    k_v: float = option(0.55, "speed per metre of distance to the reference point", minimum=0.0)
    k_w: float = option(1.0, "turn rate per radian of heading error", minimum=0.0)


class ProportionalController(Controller):
    """The proportional law of the module docstring, ``baseline`` in the registry.

    Parameters
    ----------
    scenario
        The problem (its reference and control bounds).
    **options
        :class:`BaselineOptions` fields as keywords.
    """

    name = "baseline"
    Options = BaselineOptions
    options: BaselineOptions

    def solve(self, k: int, x: np.ndarray) -> Decision:
        r = self.scenario.reference_at(k)
        v = self.options.k_v * np.linalg.norm(x[:2] - r[:2])
        w = self.options.k_w * wrap_angle(r[2] - x[2])
        return Decision(u=np.clip([v, w], self.u_min, self.u_max))
