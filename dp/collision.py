r"""The collision penalty of a position, tabulated once per scenario on a raster of the workspace.

The grid MDP (``collision_model = "next"``) charges a transition for the position it leads to,
``p = m_xy + r_{t+1}`` (the mean next position in the world frame):

    C_coll    * [clearance(p) < safety_margin]                    the margin, at the mean
  + C_contact * P( clearance(p + w) < 0 ),   w ~ N(0, diag(sigma_x^2, sigma_y^2))   leaving the free space

``clearance`` is :meth:`Scenario.clearance`, the signed distance to the free space's boundary.
The margin is the buffer the scenario asks every controller to keep; like the CECs' constraint
it applies to the planned (mean) position.  Leaving the free space is what a collision is, and it
is priced with the noise the policy plans for.  Neither term depends on the error grid: an
obstacle is as sharp far from the reference, where the grid is coarse, as on the path.

:class:`CollisionField` evaluates both on a raster (spacing ``h``, default 1 cm, padded by four
standard deviations): the margin indicator as it is, the contact indicator convolved with the
separable Gaussian (``scipy.ndimage.gaussian_filter``, nearest-value extension: beyond the raster
lies the outside of the workspace, where both indicators are 1), and interpolates bilinearly
(so the margin's step is spread over one raster cell).  Points off the raster take the value at
its edge, outside the workspace: the full penalty.  Each indicator is sampled as a ramp one
cell wide across its edge, which places the interpolated step (and its blur) at the edge to
within the clearance's curvature, instead of up to half a cell off.
"""

from __future__ import annotations

import numpy as np
from scipy.ndimage import gaussian_filter

from mpc.scenario import Scenario

RASTER_SPACING = 0.01  # metres


def _step(clearance: np.ndarray, level: float, h: float) -> np.ndarray:
    """``[clearance < level]`` sampled without aliasing: a ramp one raster cell wide across the edge, so
    that the interpolated (and the blurred) step sits where the edge is, not on the nearest node."""
    return np.clip(0.5 - (clearance - level) / h, 0.0, 1.0)


class CollisionField:
    """``penalty(x, y)``: the module docstring's two terms at world positions ``x``, ``y`` (broadcasting)."""

    def __init__(
        self, scenario: Scenario, margin_penalty: float, contact_penalty: float, spacing: float = RASTER_SPACING
    ):
        sx, sy = (float(s) for s in scenario.noise.std[:2])
        xmin, xmax, ymin, ymax = scenario.limits.workspace
        pad = 4.0 * max(sx, sy) + 2.0 * spacing
        self.h = float(spacing)
        self.x0, self.y0 = xmin - pad, ymin - pad
        nx = int(np.ceil((xmax - xmin + 2 * pad) / spacing)) + 1
        ny = int(np.ceil((ymax - ymin + 2 * pad) / spacing)) + 1
        xs = self.x0 + spacing * np.arange(nx)
        ys = self.y0 + spacing * np.arange(ny)
        clear = scenario.clearance(np.stack(np.meshgrid(xs, ys, indexing="ij"), axis=-1))
        contact = _step(clear, 0.0, spacing)
        if sx > 0 or sy > 0:
            contact = gaussian_filter(contact, sigma=(sx / spacing, sy / spacing), mode="nearest", truncate=4.0)
        table = float(margin_penalty) * _step(clear, scenario.safety_margin, spacing) + float(contact_penalty) * contact
        self.table = table.astype(np.float32)

    def __call__(self, x, y) -> np.ndarray:
        """The penalty at ``(x, y)`` (arrays that broadcast), float32."""
        nx, ny = self.table.shape
        gx = np.clip((np.asarray(x, dtype=float) - self.x0) / self.h, 0.0, nx - 1.000001)
        gy = np.clip((np.asarray(y, dtype=float) - self.y0) / self.h, 0.0, ny - 1.000001)
        ix, iy = gx.astype(np.intp), gy.astype(np.intp)
        fx, fy = (gx - ix).astype(np.float32), (gy - iy).astype(np.float32)
        T = self.table
        a = T[ix, iy] + fx * (T[ix + 1, iy] - T[ix, iy])
        b = T[ix, iy + 1] + fx * (T[ix + 1, iy + 1] - T[ix, iy + 1])
        return a + fy * (b - a)

    def on_grid(self, px: np.ndarray, py: np.ndarray) -> np.ndarray:
        """The penalty on tensor grids: ``px`` ``(..., n_x)`` and ``py`` ``(..., n_y)`` give ``(..., n_x, n_y)``."""
        return self(px[..., :, None], py[..., None, :])
