"""Sweep: boustrophedon lanes over the floor, then the frontier chooser for what the lanes left.

The mapping store learns a camera's table only where the robot's body has been seen, so the cheapest way
to teach it is to pass over every strip of floor once. `SweepExplorer` lays straight lanes (along the
map's axis that gives fewer lane pieces, `lane_spacing_m` apart: a little less than the body's width) over
the floor where the robot's centre may go when it keeps `lane_clearance_m` from the walls (closer than the
planning inflation, so the strips along the walls are swept too). Each lane piece is tracked at sample
points; a sample is swept once the robot's centre passes within `lane_passed_m`. The next piece is the unswept run whose nearer end costs least to reach (travel
cost on the inflated grid, plus turning, plus a penalty where the tables say the floor is out of every
camera's view): at the end of one lane that is the neighbouring lane, so the robot sweeps back and forth.
When no lane is left, `FrontierExplorer` picks up the cells the lanes missed.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import replace

import numpy as np
from scipy import ndimage

from schemas.prior_map import PriorMap
from services.navigator.grid import FaceDistance, OccupancyGrid, rasterize
from services.navigator.planner import CostField, PlannerConfig
from services.navigator.pursuit import PursuitConfig
from services.navigator.wander import ExplorationMemory, FrontierExplorer, WanderConfig

LaneKey = tuple[str, int, int]  # ("lane", entry sample, exit sample) or ("cell", row, col)


class SweepExplorer:
    """Lane sweep first, frontier cells after (see module docstring). Keys name what was chosen."""

    def __init__(
        self,
        grid: OccupancyGrid,
        memory: ExplorationMemory,
        config: WanderConfig,
        lane_clearance_m: float,
        planner: PlannerConfig | None = None,
        prior_map: PriorMap | None = None,
    ) -> None:
        self.grid = grid
        self.memory = memory
        self.config = config
        self.frontier = FrontierExplorer(grid, memory, config, planner)
        clearance = min(lane_clearance_m, grid.inflation_m)
        self.lane_grid = replace(grid, inflation_m=clearance)
        # Lanes are laid on a finer raster of the map when there is one: the first and last lanes then lie
        # within a few centimetres of the lane clearance from the walls.
        fine = self.lane_grid
        if prior_map is not None:
            fine = rasterize(prior_map, 0.25 * grid.resolution_m, clearance, config.lane_wall_extra_m)
        self.samples, self.piece = (
            lay_lanes(fine, config.lane_spacing_m, config.lane_sample_m)
            if config.lane_spacing_m > 0
            else (np.zeros((0, 2)), np.zeros(0, np.int64))
        )
        self._face_distance: Callable[[np.ndarray], np.ndarray] | None = None
        if prior_map is not None:
            self._face_distance = FaceDistance(prior_map, config.lane_wall_extra_m)
        if self._face_distance is not None and len(self.samples):
            _stretch_ends(self.samples, self.piece, self._face_distance, clearance, 0.25 * grid.resolution_m)
        self.lane_clearance_m = clearance
        self.swept = np.zeros(len(self.samples), bool)
        self._beside = _beside(self.samples, self.piece, config.lane_spacing_m)
        if self._face_distance is not None and len(self.samples) and config.lane_push_m > 0:
            _push_out(
                self.samples, self.piece, self._beside, self._face_distance, clearance, config.lane_push_m
            )
        self._xy: tuple[float, float] | None = None
        self._blocked_until = np.zeros(len(self.samples), np.int64)
        self._lane_axis = _lane_axis(self.samples, self.piece)
        self._approach = self._approach_cells()
        self._sample_cell = np.array([memory.cell_of((float(x), float(y))) for x, y in self.samples]).reshape(
            -1, 2
        )

    def _approach_cells(self) -> np.ndarray:
        """(N, 2) the inflated-grid cell nearest each sample (where transit paths end)."""
        g = self.grid
        out = np.full((len(self.samples), 2), -1, np.int64)
        if not len(self.samples) or not g.traversable.any():
            return out
        _, (ri, ci) = ndimage.distance_transform_edt(~g.traversable, return_indices=True)
        cells = g.to_cell(self.samples)
        ok = g.inside(cells)
        out[ok] = np.stack([ri[cells[ok, 0], cells[ok, 1]], ci[cells[ok, 0], cells[ok, 1]]], axis=1)
        return out

    def observe(self, xy: tuple[float, float], heading_rad: float | None = None) -> None:
        """The robot's centre is at `xy`: samples within `lane_passed_m` are swept; with `heading_rad`, only
        while it heads along their lane within `lane_along_rad` (crossing a lane on the way elsewhere
        would split it in two runs, and each run costs a lane change)."""
        self._xy = xy
        if len(self.samples):
            d = np.hypot(self.samples[:, 0] - xy[0], self.samples[:, 1] - xy[1])
            passed = d <= self.config.lane_passed_m
            axis = self._lane_axis
            if heading_rad is not None and axis is not None and self.config.lane_along_rad < math.pi / 2:
                facing = abs(math.cos(heading_rad) * axis[0] + math.sin(heading_rad) * axis[1])
                if facing < math.cos(self.config.lane_along_rad):
                    passed &= d <= self.config.lane_end_m  # across the lanes: only a run's end, from any side
            self.swept |= passed

    def lanes_left(self) -> int:
        """Samples still to sweep."""
        return int(self._todo(0).sum())

    def _todo(self, stamp_ns: int) -> np.ndarray:
        if not len(self.samples):
            return np.zeros(0, bool)
        todo = ~self.swept & (self._blocked_until <= stamp_ns)
        if self.config.lane_hidden_skip < 1.0 and todo.any():
            # Floor amid visited floor no camera's table answers is out of every camera's view: no use.
            hidden = self.memory.hidden_share()[self._sample_cell[:, 0], self._sample_cell[:, 1]]
            todo &= hidden < self.config.lane_hidden_skip
        return todo

    def choose(
        self, pose: tuple[float, float, float], stamp_ns: int, grid: OccupancyGrid | None = None
    ) -> tuple[LaneKey, list[tuple[float, float]]] | None:
        """The next lane run (or frontier cell) and the path there and along it; None when nothing is left."""
        todo = self._todo(stamp_ns)
        if self.config.lane_clutter_shut and grid is not None and grid is not self.grid and todo.any():
            todo &= ~self._shut_by_clutter(self.samples, grid)
        if todo.any():
            field = (
                self.frontier.field
                if grid is None or grid is self.grid
                else CostField(grid, self.frontier.field.config)
            )
            if field.solve((pose[0], pose[1])):
                choice = self._choose_lane(pose, todo, field, grid or self.grid)
                if choice is not None:
                    return choice
        picked = self.frontier.choose(pose, stamp_ns, grid)
        if picked is None:
            return None
        (r, c), path = picked
        return ("cell", r, c), path

    def _choose_lane(
        self, pose: tuple[float, float, float], todo: np.ndarray, field: CostField, grid: OccupancyGrid
    ) -> tuple[LaneKey, list[tuple[float, float]]] | None:
        runs = _runs(todo, self.piece)
        if self.config.lane_skip_single and any(a != b for a, b in runs):
            runs = [(a, b) for a, b in runs if a != b]  # a lane's end left over: not worth a trip of its own
        if not runs:
            return None
        cfg = self.config
        fine = field.cost_m
        hidden = self.memory.hidden_share()
        ends = np.array([(a, b) for a, b in runs] + [(b, a) for a, b in runs])  # (entry, exit)
        entry = ends[:, 0]
        ap = self._approach[entry]
        valid = ap[:, 0] >= 0
        cost = np.full(len(ends), np.inf)
        cost[valid] = fine[ap[valid, 0], ap[valid, 1]]
        xy = self.samples[entry]
        cost += np.hypot(*(grid.to_xy(np.maximum(ap, 0)) - xy).T)
        bearing = np.arctan2(xy[:, 1] - pose[1], xy[:, 0] - pose[0])
        near = np.hypot(xy[:, 0] - pose[0], xy[:, 1] - pose[1]) < 0.1
        turn = np.where(near, 0.0, np.abs(np.arctan2(np.sin(bearing - pose[2]), np.cos(bearing - pose[2]))))
        # Turning onto the lane at its entry, from the way the robot arrives.
        along = self.samples[ends[:, 1]] - xy
        lane_dir = np.arctan2(along[:, 1], along[:, 0])
        arrive = np.where(near, pose[2], bearing)
        turn2 = np.abs(np.arctan2(np.sin(lane_dir - arrive), np.cos(lane_dir - arrive)))
        turn2[ends[:, 0] == ends[:, 1]] = 0.0
        cost += cfg.lane_turn_cost_m * (turn + turn2) / math.pi
        rc = self._sample_cell[entry]
        cost += cfg.lane_hidden_cost_m * hidden[rc[:, 0], rc[:, 1]]
        focus = self.memory.focus
        if len(focus):
            # Nearest approach of each run to where a held target's camera saw the robot.
            d = np.min(np.hypot(*(self.samples[:, None, :] - focus[None, :, :]).transpose(2, 0, 1)), axis=1)
            near = np.array([d[a : b + 1].min() for a, b in runs] * 2)
            cost -= cfg.lane_focus_bonus_m * np.exp(-((near / cfg.lane_focus_radius_m) ** 2))
        # A run with floor still to sweep on both sides would leave a strip behind: sweep from the edges in.
        left = np.zeros(len(self.samples) + 1, bool)
        left[:-1] = todo
        both = left[self._beside[:, 0]] & left[self._beside[:, 1]]
        neither = ~left[self._beside[:, 0]] & ~left[self._beside[:, 1]]
        inner = np.array([both[a : b + 1].mean() > 0.5 for a, b in runs] * 2)
        # ... and a strip with swept floor (or walls) on both sides is taken while the robot is near it.
        alone = np.array([neither[a : b + 1].mean() > 0.5 for a, b in runs] * 2)
        cost += cfg.lane_inner_cost_m * inner - cfg.lane_alone_bonus_m * alone
        # A short run is a lane's end left over: worth a trip only when little else is left nearby.
        run_m = np.hypot(*(self.samples[ends[:, 1]] - self.samples[ends[:, 0]]).T)
        cost += cfg.lane_short_cost_m * np.clip(1.0 - run_m / cfg.lane_short_m, 0.0, 1.0)
        if not np.isfinite(cost).any():
            return None
        k = int(np.argmin(cost))
        a, b = int(ends[k, 0]), int(ends[k, 1])
        entry_xy = (float(self.samples[a, 0]), float(self.samples[a, 1]))
        exit_xy = (float(self.samples[b, 0]), float(self.samples[b, 1]))
        lane = [entry_xy] if a == b else [entry_xy, exit_xy]
        lane_grid = (
            self.lane_grid if grid is self.grid else replace(grid, inflation_m=self.lane_grid.inflation_m)
        )
        if lane_grid.segment_traversable(np.asarray(pose[:2]), np.asarray(entry_xy)):
            path = [(pose[0], pose[1]), *lane]
        else:
            transit = field.path_to((int(self._approach[a, 0]), int(self._approach[a, 1])))
            if transit is None:
                return None
            transit[0] = (pose[0], pose[1])
            path = [*transit, *lane]
        return ("lane", a, b), path

    def uturn(
        self, key: LaneKey, pose: tuple[float, float, float], stamp_ns: int, grid: OccupancyGrid | None = None
    ) -> tuple[LaneKey, list[tuple[float, float]], tuple[float, float], float] | None:
        """Near the end of lane run `key`: when a run still to sweep on the neighbouring lane starts beside
        this one's end, the other way, turn into it on an arc instead of stopping at the end and turning in
        place (of two, the one with swept floor or a wall beyond it). The turn is two quarter circles of
        `uturn_radius_m` (at most half the lanes' distance; a half circle then) joined by a straight stretch
        along the nearer of the two lane ends (where the lanes keep their clearance from the wall). Returns
        (the new run's key, the path: the turn's start on this lane, the turn, then along the new lane to its
        exit; the turn's start point; its radius), and marks the lane ends the arc passes by as swept; None when no such turn fits."""
        if key[0] != "lane" or key[1] == key[2] or self._face_distance is None:
            return None
        a, b = key[1], key[2]
        lane_b = self.samples[b]
        u = lane_b - self.samples[a]
        u = u / max(float(np.hypot(*u)), 1e-9)
        todo = self._todo(stamp_ns)
        lo, hi = sorted((a, b))
        todo[lo : hi + 1] = False
        if not todo.any():
            return None
        n = np.array([-u[1], u[0]])
        spacing = self.config.lane_spacing_m
        left = np.zeros(len(self.samples) + 1, bool)
        left[:-1] = todo
        best: tuple[tuple[bool, float], int, int, float] | None = None
        if self.config.uturn_pick == "choose":
            grid_ = grid or self.grid
            field = (
                self.frontier.field if grid_ is self.grid else CostField(grid_, self.frontier.field.config)
            )
            if not field.solve((pose[0], pose[1])):
                return None
            choice = self._choose_lane((pose[0], pose[1], math.atan2(u[1], u[0])), todo, field, grid_)
            if choice is None or choice[0][1] == choice[0][2]:
                return None
            cands = [(choice[0][1], choice[0][2])]
        else:
            cands = [(r0, r1) for r0, r1 in _runs(todo, self.piece) if r0 != r1]
        for r0, r1 in cands:
            for a2, b2 in ((r0, r1), (r1, r0)):
                u2 = self.samples[b2] - self.samples[a2]
                u2 = u2 / max(float(np.hypot(*u2)), 1e-9)
                rel = self.samples[a2] - lane_b
                lateral = float(rel @ n)
                if (
                    float(u2 @ u) > -0.95
                    or not 0.5 * spacing <= abs(lateral) <= 1.5 * spacing
                    or abs(float(rel @ u)) > self.config.uturn_end_offset_m
                ):
                    continue
                # Prefer a lane with swept floor (or a wall) beyond it: sweep from the edges in.
                far = self._far_side((r0 + r1) // 2, lane_b)
                span = self._beside[min(r0, r1) : max(r0, r1) + 1, far]
                inner = bool(left[span].mean() > 0.5)
                rank = (inner, abs(lateral))
                if best is None or rank < best[0]:
                    best = (rank, a2, b2, lateral)
        if best is None:
            return None
        _, a2, b2, lateral = best
        key2: LaneKey = ("lane", a2, b2)
        u2 = self.samples[b2] - self.samples[a2]
        u2 = u2 / max(float(np.hypot(*u2)), 1e-9)
        xy = np.asarray(pose[:2], np.float64)
        width = abs(lateral)
        r = min(width / 2, self.config.uturn_radius_m or width / 2)
        s_start = min(float(lane_b @ u), float(self.samples[a2] @ u)) - r
        s_start = max(s_start, float(xy @ u))  # already past it: turn from here
        start = lane_b + (s_start - float(lane_b @ u)) * u
        side = n if lateral > 0 else -n
        # Quarter circle of radius r, straight across (when the lanes are wider apart than 2r), quarter circle.
        phi = np.linspace(0.0, math.pi / 2, 5)[1:]
        first = start + r * side - r * np.cos(phi)[:, None] * side + r * np.sin(phi)[:, None] * u
        c2 = start + (width - r) * side
        phi2 = np.linspace(math.pi / 2, math.pi, 5)[1 if width - 2 * r < 0.01 else 0 :]
        second = c2 - r * np.cos(phi2)[:, None] * side + r * np.sin(phi2)[:, None] * u
        arc = np.vstack([first, second])
        check = np.vstack([start, arc])
        if (self._face_distance(check) < self.lane_clearance_m - 0.01).any():
            return None
        if grid is not None and grid is not self.grid and self._shut_by_clutter(check, grid).any():
            return None  # sonar-seen clutter in the way
        end = arc[-1]
        self.swept[lo : hi + 1] = True
        lo2, hi2 = sorted((a2, b2))
        idx = np.arange(lo2, hi2 + 1)
        self.swept[idx[(self.samples[idx] - end) @ u2 < 0.0]] = True  # the new lane's end the arc passed by
        path = [(float(xy[0]), float(xy[1]))]
        if float(np.hypot(*(start - xy))) > 0.02:
            path.append((float(start[0]), float(start[1])))
        path += [(float(x), float(y)) for x, y in arc]
        path.append((float(self.samples[b2, 0]), float(self.samples[b2, 1])))
        return key2, path, (float(start[0]), float(start[1])), r

    def _shut_by_clutter(self, xy: np.ndarray, grid: OccupancyGrid) -> np.ndarray:
        """(N,) bool: sonar-seen clutter on `grid` (not on the map) comes nearer to these points than the
        lanes keep from walls."""
        seen = grid.clearance_at(xy)
        return (seen < self.grid.clearance_at(xy) - 1e-9) & (seen < self.lane_clearance_m)

    def _far_side(self, i: int, xy: np.ndarray) -> int:
        """Which side of sample `i` (0 or 1, as in `_beside`) faces away from the point `xy`."""
        n = len(self.samples)
        d = [math.inf if j >= n else float(np.hypot(*(self.samples[j] - xy))) for j in self._beside[i]]
        return int(d[1] > d[0])

    def reached_m(self, key: LaneKey | None) -> float:
        """How near the path's end counts as there: lanes are driven to their very end (by the wall)."""
        return self.config.lane_end_m if key is not None and key[0] == "lane" else self.config.reached_m

    def finished(self, key: LaneKey) -> bool:
        """The robot reached the chosen run's exit (or visited the chosen cell once more)."""
        if key[0] == "lane":
            x, y = self._xy if self._xy is not None else (math.inf, math.inf)
            return bool(
                math.hypot(self.samples[key[2], 0] - x, self.samples[key[2], 1] - y) <= self.config.lane_end_m
            )
        return bool(self.memory.visits[key[1], key[2]] > self.frontier.visits_at_choice)

    def on_lane(self, key: LaneKey | None) -> bool:
        """The chosen run is a lane (kept until it is finished or blocked, not re-chosen on a timer)."""
        return key is not None and key[0] == "lane"

    def blacklist(self, key: LaneKey, stamp_ns: int) -> None:
        """The robot could not get along this run (or to this cell): skip it for `blacklist_s`."""
        if key[0] == "lane":
            lo, hi = sorted((key[1], key[2]))
            idx = np.arange(lo, hi + 1)
            if self._xy is not None:
                # Blocked on the lane itself: only the stretch in front of the robot is shut (clutter the
                # map does not show), for longer; the rest of the run stays to be swept.
                d = np.hypot(self.samples[idx, 0] - self._xy[0], self.samples[idx, 1] - self._xy[1])
                near = idx[d <= self.config.lane_block_radius_m]
                if len(near):
                    self._blocked_until[near] = stamp_ns + int(self.config.lane_block_s * 1e9)
                    return
            self._blocked_until[idx] = stamp_ns + int(self.config.blacklist_s * 1e9)
        else:
            self.frontier.blacklist((key[1], key[2]), stamp_ns)

    def pursuit(self, key: LaneKey | None, base: PursuitConfig) -> tuple[PursuitConfig, bool]:
        """How to follow the chosen path: lanes with a short look-ahead, stopping at the end (lanes end at
        walls); frontier paths as before."""
        if key is not None and key[0] == "lane":
            return replace(base, lookahead_m=self.config.lane_lookahead_m), True
        return base, False

    def restart(self) -> None:
        """Everything swept: start another round."""
        self.swept[:] = False
        self.memory.visits[:] = 0


def lay_lanes(grid: OccupancyGrid, spacing_m: float, sample_m: float) -> tuple[np.ndarray, np.ndarray]:
    """Straight lanes over the grid's traversable cells, `spacing_m` apart, along x or y (whichever gives
    fewer pieces). Returns (N, 2) sample points, ordered along each piece, and (N,) the piece of each."""
    best: tuple[np.ndarray, np.ndarray] | None = None
    for axis in (0, 1):
        samples, piece = _lanes_along(grid, axis, spacing_m, sample_m)
        if best is None or (len(piece) and piece.max() < best[1].max(initial=-1)):
            best = (samples, piece)
    assert best is not None
    return best


def _lanes_along(
    grid: OccupancyGrid, axis: int, spacing_m: float, sample_m: float
) -> tuple[np.ndarray, np.ndarray]:
    """Lanes along x (axis 0: one lane per chosen row) or y (axis 1: per chosen column)."""
    t = grid.traversable if axis == 0 else grid.traversable.T
    res = grid.resolution_m
    rows = np.nonzero(t.any(axis=1))[0]
    samples: list[tuple[float, float]] = []
    piece: list[int] = []
    if not len(rows):
        return np.zeros((0, 2)), np.zeros(0, np.int64)
    # Evenly spaced from the first row to the last (no wider than spacing_m): both strips by the walls swept.
    n = int(math.ceil((rows[-1] - rows[0]) * res / spacing_m - 1e-9)) + 1
    chosen = sorted({int(round(r)) for r in np.linspace(rows[0], rows[-1], n)})
    k = 0
    for r in chosen:
        line = t[r]
        if not line.any():
            continue
        edges = np.diff(np.concatenate([[0], line.astype(np.int8), [0]]))
        for c0, c1 in zip(np.nonzero(edges == 1)[0], np.nonzero(edges == -1)[0] - 1, strict=True):
            n = max(1, int(math.ceil((c1 - c0) * res / sample_m)))
            cols = np.linspace(c0, c1, n + 1) if c1 > c0 else np.array([float(c0)])
            for c in cols:
                across = (r + 0.5) * res
                length = (c + 0.5) * res
                x, y = (length, across) if axis == 0 else (across, length)
                samples.append((grid.xmin_m + x, grid.ymin_m + y))
                piece.append(k)
            k += 1
    return np.asarray(samples, np.float64).reshape(-1, 2), np.asarray(piece, np.int64)


def _beside(samples: np.ndarray, piece: np.ndarray, spacing_m: float) -> np.ndarray:
    """(N, 2) for each sample the nearest sample of the neighbouring lane on either side (index N: none)."""
    n = len(samples)
    out = np.full((n, 2), n, np.int64)
    d = _lane_axis(samples, piece)
    if d is None:
        return out
    along = samples @ d
    across = samples @ np.array([-d[1], d[0]])
    da = along[None, :] - along[:, None]
    dc = across[None, :] - across[:, None]
    near = np.abs(da) <= 0.15
    for side, sign in ((0, -1.0), (1, 1.0)):
        ok = near & (sign * dc > 0.5 * spacing_m) & (sign * dc < 1.5 * spacing_m)
        score = np.where(ok, np.abs(da) + np.abs(dc), np.inf)
        best = np.argmin(score, axis=1)
        has = np.isfinite(score[np.arange(n), best])
        out[has, side] = best[has]
    return out


def _stretch_ends(
    samples: np.ndarray,
    piece: np.ndarray,
    distance: Callable[[np.ndarray], np.ndarray],
    clearance_m: float,
    max_m: float,
) -> None:
    """Move each lane piece's end samples outward along the lane, up to `max_m`, as far as the exact distance
    to the walls still keeps `clearance_m` (the raster leaves up to a cell's width short of it)."""
    steps = np.linspace(0.0, max_m, 11)
    for k in np.unique(piece):
        idx = np.nonzero(piece == k)[0]
        if len(idx) < 2:
            continue
        for end, inner in ((idx[0], idx[1]), (idx[-1], idx[-2])):
            d = samples[end] - samples[inner]
            d = d / max(float(np.hypot(*d)), 1e-9)
            cand = samples[end] + steps[:, None] * d
            ok = distance(cand) >= clearance_m
            n = int(np.argmin(ok)) if not ok.all() else len(ok)
            if n > 0:
                samples[end] = cand[n - 1]


def _push_out(
    samples: np.ndarray,
    piece: np.ndarray,
    beside: np.ndarray,
    distance: Callable[[np.ndarray], np.ndarray],
    clearance_m: float,
    max_m: float,
) -> None:
    """Move each lane piece with no lane beside it on one side (the outer lanes) across toward that side,
    as a whole and up to `max_m`, as far as the exact distance to the walls still keeps `clearance_m`: the
    raster lays the outer lanes up to a fine cell short of it, and the strip of floor along the wall then
    stays just out of the body's reach."""
    d = _lane_axis(samples, piece)
    if d is None:
        return
    normal = np.array([-d[1], d[0]])
    steps = np.linspace(0.0, max_m, 11)[1:]
    n = len(samples)
    for k in np.unique(piece):
        idx = np.nonzero(piece == k)[0]
        for side, sign in ((0, -1.0), (1, 1.0)):
            if (beside[idx, side] < n).any() or not (beside[idx, 1 - side] < n).any():
                continue  # a lane beside it on that side somewhere (or none on either: a lone piece)
            shift = sign * steps[:, None] * normal
            # The whole piece moves by the step its tightest sample allows: lanes stay straight.
            ok = np.stack([distance(samples[idx] + s) >= clearance_m for s in shift])
            m = int(np.argmin(ok.all(axis=1))) if not ok.all() else len(steps)
            if m > 0:
                samples[idx] += shift[m - 1]


def _runs(todo: np.ndarray, piece: np.ndarray) -> list[tuple[int, int]]:
    """Maximal runs (first, last sample index) of consecutive to-do samples within one piece."""
    runs = []
    start = None
    for i in range(len(todo)):
        if todo[i] and start is None:
            start = i
        if start is not None and (not todo[i] or piece[i] != piece[start]):
            runs.append((start, i - 1))
            start = i if todo[i] else None
    if start is not None:
        runs.append((start, len(todo) - 1))
    return runs


def _lane_axis(samples: np.ndarray, piece: np.ndarray) -> np.ndarray | None:
    """The unit vector along the lanes (all pieces are parallel: `lay_lanes` lays them along x or y), from
    the first piece of two or more samples; None when there is none."""
    for k in np.unique(piece):
        idx = np.nonzero(piece == k)[0]
        if len(idx) >= 2:
            d = samples[idx[-1]] - samples[idx[0]]
            return d / max(float(np.hypot(*d)), 1e-9)
    return None
