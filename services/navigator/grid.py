"""The planning grid: the prior map rasterized into cells, with each cell's clearance to the nearest wall.

A cell is *occupied* when its centre is outside the outline, inside an obstacle, or within half a cell of a
wall segment. *Clearance* is the exact Euclidean distance from a free cell's centre to the nearest wall face
of the map; obstacles added later (sonar-seen clutter) count from the near edge of their cells (scipy's exact
distance transform). The robot's centre may be in a cell only when the clearance is at least the
inflation radius (robot radius plus a safety margin): that is the inflated free space A* searches.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from schemas.prior_map import PriorMap
from services.localizer.freespace import distance_to_segments


@dataclass(frozen=True)
class OccupancyGrid:
    """A rasterized prior map. Row i covers y in [ymin + i·res, ymin + (i+1)·res); column j likewise in x."""

    xmin_m: float
    ymin_m: float
    resolution_m: float
    occupied: np.ndarray  # (rows, cols) bool
    clearance_m: np.ndarray  # (rows, cols) float, distance from each cell centre to the nearest occupied cell
    inflation_m: float

    @property
    def shape(self) -> tuple[int, int]:
        """(rows, cols)."""
        return self.occupied.shape  # type: ignore[return-value]

    @property
    def traversable(self) -> np.ndarray:
        """(rows, cols) bool: cells where the robot's centre keeps `inflation_m` from every wall."""
        return self.clearance_m >= self.inflation_m

    def to_cell(self, xy: np.ndarray) -> np.ndarray:
        """(N, 2) metres -> (N, 2) int (row, col); may lie outside the grid (see `inside`)."""
        xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
        col = np.floor((xy[:, 0] - self.xmin_m) / self.resolution_m).astype(np.int64)
        row = np.floor((xy[:, 1] - self.ymin_m) / self.resolution_m).astype(np.int64)
        return np.stack([row, col], axis=1)

    def to_xy(self, cells: np.ndarray) -> np.ndarray:
        """(N, 2) (row, col) -> (N, 2) metres of the cell centres."""
        cells = np.asarray(cells).reshape(-1, 2)
        x = self.xmin_m + (cells[:, 1] + 0.5) * self.resolution_m
        y = self.ymin_m + (cells[:, 0] + 0.5) * self.resolution_m
        return np.stack([x, y], axis=1)

    def inside(self, cells: np.ndarray) -> np.ndarray:
        """(N,) bool: the (row, col) cells lie within the grid."""
        cells = np.asarray(cells).reshape(-1, 2)
        rows, cols = self.shape
        return (cells[:, 0] >= 0) & (cells[:, 0] < rows) & (cells[:, 1] >= 0) & (cells[:, 1] < cols)

    def clearance_at(self, xy: np.ndarray) -> np.ndarray:
        """(N,) clearance in metres at points (0 outside the grid)."""
        cells = self.to_cell(xy)
        ok = self.inside(cells)
        out = np.zeros(len(cells))
        out[ok] = self.clearance_m[cells[ok, 0], cells[ok, 1]]
        return out

    def is_traversable(self, xy: np.ndarray) -> np.ndarray:
        """(N,) bool: the robot's centre may be at these points."""
        return self.clearance_at(xy) >= self.inflation_m

    def segment_traversable(self, a_xy: np.ndarray, b_xy: np.ndarray, extra_m: float = 0.0) -> bool:
        """True when every point of the straight segment a→b (sampled at half a cell) keeps the inflation
        distance plus `extra_m` from the walls."""
        a, b = np.asarray(a_xy, dtype=np.float64), np.asarray(b_xy, dtype=np.float64)
        n = max(2, int(np.ceil(np.linalg.norm(b - a) / (0.5 * self.resolution_m))) + 1)
        t = np.linspace(0.0, 1.0, n)[:, None]
        return bool((self.clearance_at(a + t * (b - a)) >= self.inflation_m + extra_m).all())

    def nearest_traversable(self, xy: tuple[float, float], max_dist_m: float) -> tuple[float, float] | None:
        """The traversable cell centre nearest to a point, within `max_dist_m`; None when there is none."""
        cell = self.to_cell(np.asarray(xy))[0]
        r = int(np.ceil(max_dist_m / self.resolution_m))
        rows, cols = self.shape
        r0, r1 = max(0, cell[0] - r), min(rows, cell[0] + r + 1)
        c0, c1 = max(0, cell[1] - r), min(cols, cell[1] + r + 1)
        if r0 >= r1 or c0 >= c1:
            return None
        window = self.traversable[r0:r1, c0:c1]
        if not window.any():
            return None
        rr, cc = np.nonzero(window)
        centres = self.to_xy(np.stack([rr + r0, cc + c0], axis=1))
        d = np.hypot(centres[:, 0] - xy[0], centres[:, 1] - xy[1])
        best = int(np.argmin(d))
        if d[best] > max_dist_m:
            return None
        return float(centres[best, 0]), float(centres[best, 1])

    def with_obstacles(self, points_xy: np.ndarray) -> OccupancyGrid:
        """A copy with extra occupied cells at the given points (e.g. sonar hits of unmapped clutter)."""
        points_xy = np.asarray(points_xy, dtype=np.float64).reshape(-1, 2)
        if len(points_xy) == 0:
            return self
        added = np.zeros_like(self.occupied)
        cells = self.to_cell(points_xy)
        cells = cells[self.inside(cells)]
        added[cells[:, 0], cells[:, 1]] = True
        clearance = np.minimum(self.clearance_m, _clearance(added, self.resolution_m))
        return OccupancyGrid(
            self.xmin_m, self.ymin_m, self.resolution_m, self.occupied | added, clearance, self.inflation_m
        )


#: Interior walls are lines on a prior map but built with a thickness (0.1 m in the simulator's worlds).
WALL_HALF_THICKNESS_M = 0.05


class FaceDistance:
    """Distance from points to a map's faces: the outline and obstacle edges, and the interior walls (lines on
    the map) less `wall_half_thickness_m`. The segments are taken from the map once (it is called on every
    control step)."""

    def __init__(self, prior_map: PriorMap, wall_half_thickness_m: float) -> None:
        solid = PriorMap(name=prior_map.name, outline=prior_map.outline, obstacles=prior_map.obstacles)
        self._solid = solid.segments()
        self._walls = np.asarray(
            [
                (a[0], a[1], b[0], b[1])
                for line in prior_map.walls
                for a, b in zip(line, line[1:], strict=False)
            ],
            np.float64,
        ).reshape(-1, 4)
        self._half_thickness_m = wall_half_thickness_m

    def __call__(self, xy: np.ndarray) -> np.ndarray:
        """(N,) distances of the (N, 2) points."""
        d = distance_to_segments(xy, self._solid)
        if len(self._walls):
            d = np.minimum(d, np.maximum(distance_to_segments(xy, self._walls) - self._half_thickness_m, 0.0))
        return d


def face_distance_m(xy: np.ndarray, prior_map: PriorMap, wall_half_thickness_m: float) -> np.ndarray:
    """(N,) distance from points to the map's faces (see `FaceDistance`)."""
    return FaceDistance(prior_map, wall_half_thickness_m)(xy)


def rasterize(
    prior_map: PriorMap,
    resolution_m: float,
    inflation_m: float,
    wall_half_thickness_m: float = WALL_HALF_THICKNESS_M,
) -> OccupancyGrid:
    """Rasterize a prior map: free space from `is_free` at cell centres, walls drawn along every segment;
    clearance from `face_distance_m`."""
    xmin, ymin, xmax, ymax = prior_map.bounds()
    pad = 2 * resolution_m
    xmin, ymin = xmin - pad, ymin - pad
    cols = int(np.ceil((xmax + pad - xmin) / resolution_m))
    rows = int(np.ceil((ymax + pad - ymin) / resolution_m))
    jj, ii = np.meshgrid(np.arange(cols), np.arange(rows))
    centres = np.stack(
        [xmin + (jj.ravel() + 0.5) * resolution_m, ymin + (ii.ravel() + 0.5) * resolution_m], axis=1
    )
    occupied = ~prior_map.is_free(centres).reshape(rows, cols)
    for x1, y1, x2, y2 in prior_map.segments():
        n = max(2, int(np.ceil(np.hypot(x2 - x1, y2 - y1) / (0.25 * resolution_m))) + 1)
        t = np.linspace(0.0, 1.0, n)
        c = np.floor((x1 + t * (x2 - x1) - xmin) / resolution_m).astype(np.int64)
        r = np.floor((y1 + t * (y2 - y1) - ymin) / resolution_m).astype(np.int64)
        ok = (r >= 0) & (r < rows) & (c >= 0) & (c < cols)
        occupied[r[ok], c[ok]] = True
    clearance = np.zeros(rows * cols)
    free = ~occupied.ravel()
    # Rounded so that a cell exactly 0.35 m from a wall stays traversable at a 0.35 m inflation.
    clearance[free] = np.round(face_distance_m(centres[free], prior_map, wall_half_thickness_m), 6)
    return OccupancyGrid(xmin, ymin, resolution_m, occupied, clearance.reshape(rows, cols), inflation_m)


def _clearance(occupied: np.ndarray, resolution_m: float) -> np.ndarray:
    # Distance from a free cell's centre to the nearest occupied cell's centre, less half a cell: the
    # occupied cell's near edge, so the clearance is not overstated by the rasterization.
    if not occupied.any():
        return np.full(occupied.shape, np.inf)
    d = ndimage.distance_transform_edt(~occupied) * resolution_m
    return np.where(occupied, 0.0, np.maximum(d - 0.5 * resolution_m, 0.0))
