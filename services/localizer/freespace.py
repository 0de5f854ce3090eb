"""Free space of a prior map on a grid: where a particle may be, and uniform samples of it."""

from __future__ import annotations

import math

import numpy as np

from schemas.prior_map import PriorMap


def distance_to_segments(xy: np.ndarray, segments: np.ndarray) -> np.ndarray:
    """Euclidean distance (m) from each of (N, 2) points to the nearest of (S, 4) segments."""
    if len(segments) == 0:
        return np.full(len(xy), np.inf)
    a, b = segments[:, 0:2], segments[:, 2:4]
    e = b - a
    len2 = np.maximum((e**2).sum(axis=1), 1e-12)
    best = np.full(len(xy), np.inf)
    for start in range(0, len(xy), 20_000):
        p = xy[start : start + 20_000, None, :]
        u = np.clip(((p - a) * e).sum(axis=2) / len2, 0.0, 1.0)
        d = np.sqrt(((a + u[..., None] * e - p) ** 2).sum(axis=2))
        best[start : start + 20_000] = d.min(axis=1)
    return best


class FreeSpace:
    """Grid cells (of `res_m`) whose centre is inside the outline, outside obstacles and `clearance_m` from walls."""

    def __init__(self, prior_map: PriorMap, res_m: float = 0.05, clearance_m: float = 0.0):
        xmin, ymin, xmax, ymax = prior_map.bounds()
        self.x0_m, self.y0_m, self.res_m = xmin, ymin, res_m
        self.nx = int(math.ceil((xmax - xmin) / res_m)) + 1
        self.ny = int(math.ceil((ymax - ymin) / res_m)) + 1
        gx, gy = np.meshgrid(
            xmin + res_m * np.arange(self.nx), ymin + res_m * np.arange(self.ny), indexing="ij"
        )
        centres = np.stack([gx.ravel(), gy.ravel()], axis=1)
        free = prior_map.is_free(centres)
        if clearance_m > 0:
            free[free] &= distance_to_segments(centres[free], prior_map.segments()) >= clearance_m
        if not free.any():
            raise ValueError(f"map {prior_map.name!r} has no free cell with clearance {clearance_m} m")
        self.mask = free.reshape(self.nx, self.ny)
        self.free_centres = centres[free]
        self.area_m2 = float(free.sum()) * res_m * res_m

    def contains(self, x_m: np.ndarray, y_m: np.ndarray) -> np.ndarray:
        """True where (x, y) falls in a free cell."""
        ix = np.rint((x_m - self.x0_m) / self.res_m).astype(np.intp)
        iy = np.rint((y_m - self.y0_m) / self.res_m).astype(np.intp)
        inside = (ix >= 0) & (ix < self.nx) & (iy >= 0) & (iy < self.ny)
        out = np.zeros(np.shape(x_m), dtype=bool)
        out[inside] = self.mask[ix[inside], iy[inside]]
        return out

    def sample(self, rng: np.random.Generator, n: int) -> np.ndarray:
        """n poses (x m, y m, θ rad) uniform over free space and heading."""
        cells = self.free_centres[rng.integers(0, len(self.free_centres), n)]
        jitter = rng.uniform(-self.res_m / 2, self.res_m / 2, (n, 2))
        theta = rng.uniform(-math.pi, math.pi, n)
        return np.column_stack([cells + jitter, theta])
