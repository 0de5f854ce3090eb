"""Where a robot's ground-contact pixel really is: the near edge of its footprint, towards the camera.

The contact pixel (the mean of the blob's lowest image row) sees the point of the robot's footprint with the
largest image row v, not its centre. n̂ = ∇v / |∇v| is the ground direction in which v grows fastest
(towards the camera), taken from the table's own fitted pixel → ground model: ∇v is the second row of the
inverse of that model's Jacobian, |∇v| its rows per metre.

- A circular footprint of radius r: the point is centre + r · n̂.
- A box footprint (front, rear, half width from the robot parameter file, turned by the heading): the lowest
  image row holds the corner with the largest n̂ · p and the parts of its two edges within one image row
  (along n̂) of it; the contact is the mean of those parts (each part's midpoint, weighted by its length).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from schemas.robot_model import RobotModel


@dataclass(frozen=True)
class Footprint:
    """A robot's footprint on the floor, robot frame (+x forward): a box, or a circle when `box` is False."""

    front_m: float = 0.21
    rear_m: float = 0.301
    half_width_m: float = 0.2125
    radius_m: float = 0.25
    box: bool = True

    @classmethod
    def of(cls, model: RobotModel, box: bool = True) -> Footprint:
        """The footprint of a robot parameter file (length_front_m, length_rear_m, width_m, radius_m)."""
        return cls(model.length_front_m, model.length_rear_m, model.width_m / 2, model.radius_m, box)

    def corners(self) -> np.ndarray:
        """The 4 corners (4 x 2, metres) in order around the box."""
        f, r, w = self.front_m, self.rear_m, self.half_width_m
        return np.array([(f, w), (f, -w), (-r, -w), (-r, w)])


def near_edge_offsets(
    fp: Footprint, theta_rad: np.ndarray, n_hat: np.ndarray, row_m: np.ndarray
) -> np.ndarray:
    """Offsets (N x 2, metres) from robot centres to the footprint points their contact pixels see.

    theta_rad: N headings; n_hat: N x 2 unit vectors towards the camera (zero = unknown → zero offset);
    row_m: N ground lengths of one image row along n̂.
    """
    known = np.hypot(n_hat[:, 0], n_hat[:, 1]) > 0.5
    if not fp.box:
        return np.where(known[:, None], fp.radius_m * n_hat, 0.0)
    c, s = np.cos(theta_rad), np.sin(theta_rad)
    loc = fp.corners()
    wx = c[:, None] * loc[None, :, 0] - s[:, None] * loc[None, :, 1]  # N x 4
    wy = s[:, None] * loc[None, :, 0] + c[:, None] * loc[None, :, 1]
    proj = wx * n_hat[:, :1] + wy * n_hat[:, 1:]
    idx = np.arange(len(theta_rad))
    k = np.argmax(proj, axis=1)
    ax, ay = wx[idx, k], wy[idx, k]
    sx = np.zeros(len(idx))
    sy = np.zeros(len(idx))
    sw = np.zeros(len(idx))
    for nb in ((k - 1) % 4, (k + 1) % 4):
        ex, ey = wx[idx, nb] - ax, wy[idx, nb] - ay
        d = proj[idx, k] - proj[idx, nb]
        frac = np.where(d > 1e-9, np.minimum(1.0, row_m / np.maximum(d, 1e-9)), 1.0)
        w = frac * np.hypot(ex, ey)
        sx += w * (ax + ex * frac / 2)
        sy += w * (ay + ey * frac / 2)
        sw += w
    ox = np.where(sw > 0, sx / np.maximum(sw, 1e-12), ax)
    oy = np.where(sw > 0, sy / np.maximum(sw, 1e-12), ay)
    out = np.column_stack([ox, oy])
    out[~known] = 0.0
    return out


def near_edge_offset(
    fp: Footprint, theta_rad: float, n: tuple[float, float], row_m: float
) -> tuple[float, float]:
    """`near_edge_offsets` for one sample (plain floats, for the ingest path)."""
    nx, ny = n
    if nx * nx + ny * ny < 0.25:
        return 0.0, 0.0
    if not fp.box:
        return fp.radius_m * nx, fp.radius_m * ny
    c, s = math.cos(theta_rad), math.sin(theta_rad)
    f, r, w = fp.front_m, fp.rear_m, fp.half_width_m
    pts = [(c * x - s * y, s * x + c * y) for x, y in ((f, w), (f, -w), (-r, -w), (-r, w))]
    proj = [px * nx + py * ny for px, py in pts]
    k = max(range(4), key=proj.__getitem__)
    ax, ay = pts[k]
    sx = sy = sw = 0.0
    for nb in ((k - 1) % 4, (k + 1) % 4):
        ex, ey = pts[nb][0] - ax, pts[nb][1] - ay
        d = proj[k] - proj[nb]
        frac = min(1.0, row_m / d) if d > 1e-9 else 1.0
        w = frac * math.hypot(ex, ey)
        sx += w * (ax + ex * frac / 2)
        sy += w * (ay + ey * frac / 2)
        sw += w
    return (sx / sw, sy / sw) if sw > 0 else (ax, ay)


class DirectionField:
    """n̂ and the length of one image row along it, on a coarse grid of image cells; zero where not known."""

    def __init__(self, width: int, height: int, cell_px: int = 16) -> None:
        self.cell_px = cell_px
        self.cols = (width + cell_px - 1) // cell_px
        self.rows = (height + cell_px - 1) // cell_px
        self.n = np.zeros((self.rows, self.cols, 2))
        self.row_m = np.zeros((self.rows, self.cols))
        self.known = False

    def _cell(self, u: float, v: float) -> tuple[int, int]:
        c = min(max(int(u) // self.cell_px, 0), self.cols - 1)
        r = min(max(int(v) // self.cell_px, 0), self.rows - 1)
        return r, c

    def at(self, u: float, v: float) -> tuple[tuple[float, float], float]:
        """(n̂, metres per image row) at a pixel; ((0, 0), 0) before the table has a model."""
        r, c = self._cell(u, v)
        nx, ny = self.n[r, c].tolist()
        return (nx, ny), float(self.row_m[r, c])

    def at_many(self, uv: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(N x 2 n̂, N metres per row) at N pixels."""
        c = np.clip(uv[:, 0].astype(np.int64) // self.cell_px, 0, self.cols - 1)
        r = np.clip(uv[:, 1].astype(np.int64) // self.cell_px, 0, self.rows - 1)
        return self.n[r, c], self.row_m[r, c]

    def estimate(self, pixel_to_ground: Callable[[np.ndarray], np.ndarray], step_px: float = 2.0) -> float:
        """Re-estimate from a vectorised pixel → ground model; returns the largest change of n̂ (radians)."""
        us = (np.arange(self.cols) + 0.5) * self.cell_px
        vs = (np.arange(self.rows) + 0.5) * self.cell_px
        uu, vv = np.meshgrid(us, vs)
        p = np.column_stack([uu.ravel(), vv.ravel()])
        h = step_px
        du = (pixel_to_ground(p + [h, 0]) - pixel_to_ground(p - [h, 0])) / (2 * h)
        dv = (pixel_to_ground(p + [0, h]) - pixel_to_ground(p - [0, h])) / (2 * h)
        # J = [[dx/du, dx/dv], [dy/du, dy/dv]]; grad_ground(v) = second row of J^-1 = (-dy/du, dx/du) / det J.
        det = du[:, 0] * dv[:, 1] - dv[:, 0] * du[:, 1]
        safe = np.where(det == 0, np.nan, det)
        gx, gy = -du[:, 1] / safe, du[:, 0] / safe
        norm = np.hypot(gx, gy)
        ok = np.isfinite(norm) & (norm > 0)
        n = np.zeros((p.shape[0], 2))
        n[ok, 0] = gx[ok] / norm[ok]
        n[ok, 1] = gy[ok] / norm[ok]
        row = np.zeros(p.shape[0])
        row[ok] = 1.0 / norm[ok]
        old = self.n.reshape(-1, 2)
        both = ok & (np.hypot(old[:, 0], old[:, 1]) > 0.5)
        if self.known and both.any():
            dot = np.clip((old[both] * n[both]).sum(axis=1), -1.0, 1.0)
            change = float(np.arccos(dot).max())
        else:
            change = math.pi
        self.n = n.reshape(self.rows, self.cols, 2)
        self.row_m = row.reshape(self.rows, self.cols)
        self.known = bool(ok.any())
        return change
