"""Path planning on the inflated grid: A* (8-connected, octile heuristic), a clearance cost that keeps paths
off the walls where there is room, shortcutting by line of sight, and a Dijkstra cost field for exploration.
"""

from __future__ import annotations

import heapq
import math
from dataclasses import dataclass

import numpy as np
from scipy import sparse
from scipy.sparse import csgraph

from services.navigator.grid import OccupancyGrid

_MOVES = ((-1, 0), (1, 0), (0, -1), (0, 1), (-1, -1), (-1, 1), (1, -1), (1, 1))
SQRT2 = math.sqrt(2.0)


@dataclass(frozen=True)
class PlannerConfig:
    """Planner tuning."""

    preferred_clearance_m: float = 0.35  # beyond the inflation radius; closer cells cost more
    clearance_weight: float = 1.5  # cost multiplier at the inflation boundary is 1 + weight
    snap_m: float = 0.5  # how far a start/goal outside inflated free space may be moved onto it
    shortcut_extra_m: float = 0.08  # shortcuts keep this much more than the inflation (pursuit cuts corners)


def cell_cost(grid: OccupancyGrid, config: PlannerConfig) -> np.ndarray:
    """(rows, cols) per-metre cost multiplier; inf where the robot's centre may not be."""
    excess = grid.clearance_m - grid.inflation_m
    penalty = np.clip(1.0 - excess / config.preferred_clearance_m, 0.0, 1.0)
    return np.where(grid.traversable, 1.0 + config.clearance_weight * penalty, np.inf)


def astar(
    grid: OccupancyGrid,
    start_xy: tuple[float, float],
    goal_xy: tuple[float, float],
    config: PlannerConfig | None = None,
) -> list[tuple[float, float]] | None:
    """The cheapest 8-connected cell path from start to goal as cell centres (start and goal points at the
    ends); None when the goal cannot be reached. Start and goal are snapped onto free space within `snap_m`."""
    config = config or PlannerConfig()
    start = grid.nearest_traversable(start_xy, config.snap_m)
    goal = grid.nearest_traversable(goal_xy, config.snap_m)
    if start is None or goal is None:
        return None
    cost = cell_cost(grid, config)
    rows, cols = grid.shape
    s = tuple(int(v) for v in grid.to_cell(np.asarray(start))[0])
    g = tuple(int(v) for v in grid.to_cell(np.asarray(goal))[0])

    def h(r: int, c: int) -> float:
        dr, dc = abs(r - g[0]), abs(c - g[1])
        return (max(dr, dc) + (SQRT2 - 1.0) * min(dr, dc)) * grid.resolution_m

    best = {s: 0.0}
    parent: dict[tuple[int, int], tuple[int, int]] = {}
    heap = [(h(*s), 0.0, s)]
    closed: set[tuple[int, int]] = set()
    while heap:
        _, gcost, cur = heapq.heappop(heap)
        if cur in closed:
            continue
        if cur == g:
            break
        closed.add(cur)
        r, c = cur
        for dr, dc in _MOVES:
            nr, nc = r + dr, c + dc
            if not (0 <= nr < rows and 0 <= nc < cols):
                continue
            w = cost[nr, nc]
            if not math.isfinite(w):
                continue
            if dr and dc and not (math.isfinite(cost[r, nc]) and math.isfinite(cost[nr, c])):
                continue  # no corner cutting
            step = (SQRT2 if dr and dc else 1.0) * grid.resolution_m * 0.5 * (w + cost[r, c])
            ng = gcost + step
            if ng < best.get((nr, nc), math.inf):
                best[(nr, nc)] = ng
                parent[(nr, nc)] = cur
                heapq.heappush(heap, (ng + h(nr, nc), ng, (nr, nc)))
    else:
        return None
    if g not in best:
        return None
    cells = [g]
    while cells[-1] != s:
        cells.append(parent[cells[-1]])
    cells.reverse()
    pts = [tuple(map(float, p)) for p in grid.to_xy(np.asarray(cells))]
    pts[0], pts[-1] = start, goal
    return pts  # type: ignore[return-value]


def shortcut(
    grid: OccupancyGrid, path: list[tuple[float, float]], extra_m: float = 0.0
) -> list[tuple[float, float]]:
    """String pulling: from each kept point, jump to the farthest later point in straight line of sight
    (keeping `extra_m` beyond the inflation, so path following that cuts corners still clears them)."""
    if len(path) <= 2:
        return list(path)
    out = [path[0]]
    i = 0
    while i < len(path) - 1:
        j = len(path) - 1
        while j > i + 1 and not grid.segment_traversable(np.asarray(path[i]), np.asarray(path[j]), extra_m):
            j -= 1
        out.append(path[j])
        i = j
    return out


def path_length_m(path: list[tuple[float, float]] | tuple[tuple[float, float], ...]) -> float:
    """Polyline length in metres."""
    if len(path) < 2:
        return 0.0
    p = np.asarray(path, dtype=np.float64)
    return float(np.hypot(*np.diff(p, axis=0).T).sum())


def remaining_m(
    path: list[tuple[float, float]] | tuple[tuple[float, float], ...], xy: tuple[float, float]
) -> float:
    """Distance left along a path from the point on it closest to `xy` (plus the gap to it), metres."""
    if len(path) < 2:
        return math.hypot(path[0][0] - xy[0], path[0][1] - xy[1]) if path else 0.0
    p = np.asarray(path, dtype=np.float64)
    a, b = p[:-1], p[1:]
    ab = b - a
    q = np.asarray(xy, dtype=np.float64)
    t = np.clip(((q - a) * ab).sum(axis=1) / np.maximum((ab**2).sum(axis=1), 1e-12), 0.0, 1.0)
    closest = a + t[:, None] * ab
    gaps = np.hypot(*(closest - q).T)
    k = int(np.argmin(gaps))
    seg = np.hypot(*ab.T)
    return float(gaps[k] + (1.0 - t[k]) * seg[k] + seg[k + 1 :].sum())


def plan(
    grid: OccupancyGrid,
    start_xy: tuple[float, float],
    goal_xy: tuple[float, float],
    config: PlannerConfig | None = None,
) -> list[tuple[float, float]] | None:
    """A* then shortcutting: the path the robot follows, or None when the goal is unreachable."""
    raw = astar(grid, start_xy, goal_xy, config)
    return None if raw is None else shortcut(grid, raw, (config or PlannerConfig()).shortcut_extra_m)


class CostField:
    """Dijkstra from one start over the inflated grid: the travel cost to every cell, and paths to any."""

    def __init__(self, grid: OccupancyGrid, config: PlannerConfig | None = None) -> None:
        self.grid = grid
        self.config = config or PlannerConfig()
        cost = cell_cost(grid, self.config)
        rows, cols = grid.shape
        idx = np.arange(rows * cols).reshape(rows, cols)
        src, dst, w = [], [], []
        finite = np.isfinite(cost)
        for dr, dc in _MOVES:
            r0, r1 = max(0, -dr), rows - max(0, dr)
            c0, c1 = max(0, -dc), cols - max(0, dc)
            a = finite[r0:r1, c0:c1] & finite[r0 + dr : r1 + dr, c0 + dc : c1 + dc]
            if dr and dc:
                a &= finite[r0 + dr : r1 + dr, c0:c1] & finite[r0:r1, c0 + dc : c1 + dc]
            length = (SQRT2 if dr and dc else 1.0) * grid.resolution_m
            ww = length * 0.5 * (cost[r0:r1, c0:c1] + cost[r0 + dr : r1 + dr, c0 + dc : c1 + dc])
            src.append(idx[r0:r1, c0:c1][a])
            dst.append(idx[r0 + dr : r1 + dr, c0 + dc : c1 + dc][a])
            w.append(ww[a])
        n = rows * cols
        self._graph = sparse.csr_matrix(
            (np.concatenate(w), (np.concatenate(src), np.concatenate(dst))), shape=(n, n)
        )
        self._dist = np.full(n, np.inf)
        self._pred = np.full(n, -9999, dtype=np.int64)
        self._start = -1

    def solve(self, start_xy: tuple[float, float]) -> bool:
        """Compute costs from the traversable cell nearest to `start_xy`; False when there is none nearby."""
        start = self.grid.nearest_traversable(start_xy, self.config.snap_m)
        if start is None:
            return False
        r, c = self.grid.to_cell(np.asarray(start))[0]
        self._start = int(r * self.grid.shape[1] + c)
        dist, pred = csgraph.dijkstra(self._graph, indices=self._start, return_predecessors=True)
        self._dist, self._pred = dist, pred
        return True

    @property
    def cost_m(self) -> np.ndarray:
        """(rows, cols) travel cost from the last start (inf where unreachable)."""
        return self._dist.reshape(self.grid.shape)

    def path_to(self, cell: tuple[int, int]) -> list[tuple[float, float]] | None:
        """The cheapest path (cell centres, shortcut) from the last start to a cell; None if unreachable."""
        cols = self.grid.shape[1]
        k = int(cell[0] * cols + cell[1])
        if not math.isfinite(self._dist[k]):
            return None
        chain = [k]
        while chain[-1] != self._start:
            p = int(self._pred[chain[-1]])
            if p < 0:
                return None
            chain.append(p)
        chain.reverse()
        cells = np.stack([np.asarray(chain) // cols, np.asarray(chain) % cols], axis=1)
        pts = [tuple(map(float, p)) for p in self.grid.to_xy(cells)]
        return shortcut(self.grid, pts, self.config.shortcut_extra_m)
