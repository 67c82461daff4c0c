"""The validity rules every generated suite scenario obeys.

With margin ``m`` (the scenario's ``safety_margin``) and the narrowest allowed
passage ``w = 2 m + 0.3`` m:

- the start and the reference's first point lie in free space with the margin:
  ``d(p) >= m`` for the signed distance ``d`` of :meth:`mpc.scenario.Scenario.clearance`;
- the whole reference (every step the run visits) lies inside the box with the
  margin: ``box_distance(r(k)) >= m`` for ``k = 0..steps``;
- no passage narrower than ``w``: for discs ``i != j``,
  ``||c_i - c_j|| - r_i - r_j >= w``, and for each disc and each face of the box,
  ``(distance from c_i to the face) - r_i >= w``.  Discs that touch or overlap
  fail this too: the generators redraw them rather than leave a slit.

The rules are cheap (no simulation): a generator checks every draw and redraws
until they hold.
"""

from __future__ import annotations

import numpy as np

from mpc.geometry import box_distance
from mpc.scenario import Scenario

#: the narrowest passage is ``2 * safety_margin + PASSAGE_SLACK`` metres
PASSAGE_SLACK = 0.3
_TOL = 1e-9  # a gap drawn at exactly the minimum must pass despite rounding


def min_passage(scenario: Scenario) -> float:
    """The narrowest passage the rules allow for this scenario's margin [m]."""
    return 2.0 * scenario.safety_margin + PASSAGE_SLACK


def disc_gaps(scenario: Scenario) -> tuple[np.ndarray, np.ndarray]:
    """Gaps between disc pairs (``(n, n)``, ``inf`` on the diagonal) and from each disc to the box (``(n,)``)."""
    c, r = scenario.obstacle_centers, scenario.obstacle_radii
    pair = np.linalg.norm(c[:, None, :] - c[None, :, :], axis=-1) - r[:, None] - r[None, :]
    np.fill_diagonal(pair, np.inf)
    wall = box_distance(c, scenario.limits.workspace) - r
    return pair, wall


def violations(scenario: Scenario) -> list[str]:
    """Every rule the scenario breaks, one sentence each (empty: valid)."""
    out: list[str] = []
    m = scenario.safety_margin
    r0 = scenario.reference_at(0)[:2]
    for what, p in (("start", np.asarray(scenario.start[:2])), ("the reference's first point", r0)):
        d = float(scenario.clearance(p))
        if d < m - _TOL:
            out.append(
                f"{what} ({p[0]:.3f}, {p[1]:.3f}) is {d:.3f} m from the free-space boundary, "
                f"less than the margin {m:g} m"
            )
    ref = scenario.reference_at(np.arange(scenario.steps + 1))[:, :2]
    inside = box_distance(ref, scenario.limits.workspace)
    k = int(np.argmin(inside))
    if inside[k] < m - _TOL:
        out.append(
            f"the reference at step {k} ({ref[k, 0]:.3f}, {ref[k, 1]:.3f}) is {inside[k]:.3f} m "
            f"inside the box, less than the margin {m:g} m"
        )
    if len(scenario.obstacles):
        w = min_passage(scenario)
        pair, wall = disc_gaps(scenario)
        for i, j in zip(*np.nonzero(np.triu(pair < w - _TOL)), strict=True):
            out.append(f"discs {i} and {j} leave a {pair[i, j]:.3f} m passage, narrower than {w:.2f} m")
        for i in np.nonzero(wall < w - _TOL)[0]:
            out.append(f"disc {i} leaves a {wall[i]:.3f} m passage to the box, narrower than {w:.2f} m")
    return out
