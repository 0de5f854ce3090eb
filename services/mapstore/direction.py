"""The camera's direction on the ground, per image region: where a robot's ground-contact pixel really is.

The contact pixel (the blob's lowest point along image-down) sees the point of the robot's footprint with the
largest image row v. For a footprint of radius r around the centre c that point is c + r·n̂, n̂ = ∇v / |∇v|,
the ground direction in which v grows fastest (towards the camera). n̂ comes from the table's own fitted
pixel → ground model: ∇v is the second row of the inverse of that model's Jacobian.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np


class DirectionField:
    """n̂ (unit ground vector, metres/metre) on a coarse grid of image cells; zero where not yet known."""

    def __init__(self, width: int, height: int, cell_px: int = 16) -> None:
        self.cell_px = cell_px
        self.cols = (width + cell_px - 1) // cell_px
        self.rows = (height + cell_px - 1) // cell_px
        self.n = np.zeros((self.rows, self.cols, 2))
        self.known = False

    def at(self, u: float, v: float) -> tuple[float, float]:
        """n̂ at a pixel; (0, 0) before the table has a model."""
        c = min(max(int(u) // self.cell_px, 0), self.cols - 1)
        r = min(max(int(v) // self.cell_px, 0), self.rows - 1)
        nx, ny = self.n[r, c]
        return float(nx), float(ny)

    def at_many(self, uv: np.ndarray) -> np.ndarray:
        """n̂ at N pixels (N x 2 array of u, v) -> N x 2."""
        c = np.clip(uv[:, 0].astype(np.int64) // self.cell_px, 0, self.cols - 1)
        r = np.clip(uv[:, 1].astype(np.int64) // self.cell_px, 0, self.rows - 1)
        return self.n[r, c]

    def estimate(self, pixel_to_ground: Callable[[np.ndarray], np.ndarray], step_px: float = 2.0) -> None:
        """Re-estimate n̂ from a vectorised pixel → ground model (N x 2 pixels -> N x 2 metres)."""
        us = (np.arange(self.cols) + 0.5) * self.cell_px
        vs = (np.arange(self.rows) + 0.5) * self.cell_px
        uu, vv = np.meshgrid(us, vs)
        p = np.column_stack([uu.ravel(), vv.ravel()])
        h = step_px
        du = (pixel_to_ground(p + [h, 0]) - pixel_to_ground(p - [h, 0])) / (2 * h)
        dv = (pixel_to_ground(p + [0, h]) - pixel_to_ground(p - [0, h])) / (2 * h)
        # J = [[dx/du, dx/dv], [dy/du, dy/dv]]; grad_ground(v) = second row of J^-1 = (-dy/du, dx/du) / det J.
        det = du[:, 0] * dv[:, 1] - dv[:, 0] * du[:, 1]
        gx = -du[:, 1] / np.where(det == 0, np.nan, det)
        gy = du[:, 0] / np.where(det == 0, np.nan, det)
        norm = np.hypot(gx, gy)
        ok = np.isfinite(norm) & (norm > 0)
        n = np.zeros((p.shape[0], 2))
        n[ok, 0] = gx[ok] / norm[ok]
        n[ok, 1] = gy[ok] / norm[ok]
        self.n = n.reshape(self.rows, self.cols, 2)
        self.known = bool(ok.any())
