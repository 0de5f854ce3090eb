"""Wander: exploration that teaches the cameras' tables fast, and a random walk to compare it with.

The mapping store learns a camera's image↔ground table only where the robot has driven in that camera's
view, so exploring means sweeping the floor. `ExplorationMemory` keeps a coarse grid of the floor: which
cells the robot's body has passed over (visited) and which ones the cameras' tables already answer
(from ground→pixel lookups). A cell's *need* is 1 while unvisited, small once visited but still unanswered
(another pass may give the detector a better view), 0 once answered.

`FrontierExplorer` is a utility target chooser (the frontier idea of Yamauchi 1997, weighted by need): from
one Dijkstra cost field over the inflated grid, each reachable cell scores
    utility = gain · exp(−(cost + turn cost) / decay_m),
where gain is the need within a visit radius of the cell and cost is the travel cost from the robot; the
robot drives the cheapest path to the best cell and chooses again as soon as that cell's need is met.

`RandomWalk` is the baseline: drive straight, and on meeting an obstacle turn in place by a random angle.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from services.navigator.grid import OccupancyGrid
from services.navigator.planner import CostField, PlannerConfig
from services.navigator.pursuit import wrap_angle


@dataclass(frozen=True)
class WanderConfig:
    """Exploration tuning (metres, seconds)."""

    cell_m: float = 0.3  # coarse cell of the exploration memory
    visit_radius_m: float = 0.25  # a cell counts as visited when the robot's centre passes this close
    revisit_need: float = 0.25  # need of a visited cell the tables still lack, divided by its visit count
    decay_m: float = 2.5  # utility halves about every 0.7 · decay_m of travel cost
    turn_cost_m: float = 1.2  # travel-cost equivalent of turning round (π rad) before leaving
    reached_m: float = 0.15  # close enough to the chosen cell's approach point
    min_cost_m: float = 0.6  # cells nearer than this are covered on the way anyway
    gain_radius_m: float = 0.6  # the need within this radius of a cell is what visiting it gains
    edge_weight: float = 0.0  # extra utility for cells bordering swept floor or walls (sweeps without holes)
    hidden_discount: float = 0.9  # how much less unvisited floor is worth amid floor no table answers
    hidden_radius_m: float = 0.9  # ... judged over this radius
    probe_delay_s: float = 0.0  # ask the tables about visited floor only this long after the visit (the
    # store learns a few seconds late; 5 s gave the paper mission +0.02-0.03 table coverage on seeds 0-2 but
    # cost the navigator evaluation's instant stand-in 0.02-0.05 coverage: off, reprobe_s corrects instead)
    reprobe_s: float = 20.0  # ask again about floor the tables lacked this long ago (they keep learning)
    lane_every: int = 0  # >0: only every n-th row of cells is a target (boustrophedon lanes); 0: any cell
    rechoose_s: float = 6.0  # choose again at least this often
    blacklist_s: float = 20.0  # a cell the robot could not reach is skipped this long
    # Lane sweep (sweep.py); lane_spacing_m = 0 leaves only the frontier chooser.
    lane_spacing_m: float = 0.45  # at most this between neighbouring lanes (the body is 0.5 m wide)
    lane_margin_m: float = 0.04  # lanes keep the robot radius plus this from the walls
    lane_wall_extra_m: float = 0.06  # interior walls (lines on the map) count this much nearer for lanes
    lane_sample_m: float = 0.2  # lane progress is tracked at points this far apart
    lane_push_m: float = 0.05  # outer lanes move up to this far out, to the exact clearance (sweep._push_out)
    lane_passed_m: float = 0.2  # a lane point is swept once the robot's centre passes this close
    lane_along_rad: float = 0.6  # ... while heading along the lane within this (π/2: any heading)
    lane_end_m: float = 0.04  # a lane is done when the robot's centre is this close to its end
    lane_turn_cost_m: float = 1.4  # travel-cost equivalent of turning round (π rad), to and onto a lane
    lane_hidden_cost_m: float = 3.0  # extra cost of a lane amid floor no camera's table answers
    lane_hidden_skip: float = 0.6  # lane points where this share of the asked floor around is unanswered
    lane_focus_bonus_m: float = 20.0  # less cost for a lane run passing where a held target's camera saw
    lane_focus_radius_m: float = 1.0  # the robot (times exp(-(distance / this)²)): learn that view first
    lane_inner_cost_m: float = 2.0  # extra cost of a lane with floor to sweep on both sides of it
    lane_alone_bonus_m: float = 1.0  # less cost for a lane with swept floor or walls on both sides
    lane_short_cost_m: float = 1.5  # extra cost of a run of a single sample (a lane's end left over) ...
    lane_short_m: float = 1.0  # ... falling to none for runs this long
    lane_block_radius_m: float = 0.6  # blocked on a lane: its points this near the robot are shut ...
    lane_block_s: float = 120.0  # ... this long (the rest of the run stays to be swept)
    lane_clutter_shut: bool = False  # lane points sonar-seen clutter shuts are not chosen
    lane_skip_single: bool = (
        False  # ... or leave such runs to the frontier chooser while longer ones are left
    )
    lane_lookahead_m: float = 0.3  # pure-pursuit look-ahead along lanes (short: the lane ends count)
    uturn: bool = True  # turn into the neighbouring lane on an arc (sweep.py `uturn`) instead of stop-turn-go
    uturn_peek_m: float = 0.6  # decide on the turn this far before the lane's end
    uturn_radius_m: float = 0.0  # the turn's corners (0: a half circle of half the lanes' distance)
    uturn_pick: str = "choose"
    uturn_end_offset_m: float = 0.6  # the two lanes' ends may lie this far apart along the lanes
    uturn_lookahead_m: float = -0.05  # pursuit look-ahead on the turn: its radius plus this (+0.05 until
    # session 5: with the fixes below, 1-2 cm of the lane end instead of 2-3)
    uturn_rate_frac: float = 0.9  # speed on the turn: this share of the cruise turn rate times its radius
    # Session 5: the turn fell 5-8 cm short of the lane end by the wall (the floor strip there unswept):
    uturn_keep_curvature: bool = True  # slowed on the turn (speed cap, avoidance), turn slower too: capping
    # the speed alone had turned tighter than the arc
    uturn_mapped_disc: bool = True  # on a turn, the room to a mapped wall is to the body's circle (avoid.py
    # `mapped_disc`): the corridor's square front corners stopped it 4 cm short, facing the wall
    uturn_mapped_blocks: bool = False  # a mapped wall ahead counts as the turn blocked (it had: 4 of 9
    # blocks in a paper run, each shutting the new lane's first 0.6 m for two minutes)


class ExplorationMemory:
    """Coarse floor grid: visits by the robot and answers from the cameras' tables.

    Each coarse cell is reached at its *approach point*: the traversable planning cell nearest to its centre.
    A cell is coverable when that point lies within the visit radius of the centre, and visited once the
    robot's centre has passed within the visit radius of the centre or reached the approach point (cells
    by the walls are as visited as the inflated free space lets them be).
    """

    def __init__(self, grid: OccupancyGrid, config: WanderConfig) -> None:
        self.grid = grid
        self.config = config
        rows, cols = grid.shape
        self.cell_m = config.cell_m
        self.rows = int(math.ceil(rows * grid.resolution_m / self.cell_m))
        self.cols = int(math.ceil(cols * grid.resolution_m / self.cell_m))
        self.visits = np.zeros((self.rows, self.cols), np.int32)
        self.table_known = np.zeros((self.rows, self.cols), np.int8)  # -1 lacked, 0 not asked, 1 answered
        self.in_view = np.zeros((self.rows, self.cols), bool)  # a camera saw the robot near: never hidden
        # Where a held target's camera saw the robot: the sweep goes there first.
        self.focus = np.zeros((0, 2))
        self._visited_ns = np.full((self.rows, self.cols), -1, np.int64)  # first seen visited by probe_points
        self._asked_ns = np.full((self.rows, self.cols), -1, np.int64)  # last asked by probe_points
        jj, ii = np.meshgrid(np.arange(self.cols), np.arange(self.rows))
        self._centres = np.stack(
            [grid.xmin_m + (jj + 0.5) * self.cell_m, grid.ymin_m + (ii + 0.5) * self.cell_m], axis=-1
        )
        self.approach_cell, self.approach_xy = self._approach_points()
        self.coverable = self.approach_cell[..., 0] >= 0
        self._current = (-1, -1)

    def _approach_points(self) -> tuple[np.ndarray, np.ndarray]:
        g = self.grid
        centres = self._centres.reshape(-1, 2)
        cell = np.full((len(centres), 2), -1, np.int64)
        xy = np.full((len(centres), 2), np.nan)
        if g.traversable.any():
            _, (ri, ci) = ndimage.distance_transform_edt(~g.traversable, return_indices=True)
            fine = g.to_cell(centres)
            ok = g.inside(fine)
            cell[ok] = np.stack([ri[fine[ok, 0], fine[ok, 1]], ci[fine[ok, 0], fine[ok, 1]]], axis=1)
            at = g.to_xy(np.maximum(cell, 0))
            ok &= np.hypot(*(at - centres).T) <= self.config.visit_radius_m
            cell[~ok] = -1
            xy[ok] = at[ok]
        return cell.reshape(self.rows, self.cols, 2), xy.reshape(self.rows, self.cols, 2)

    def centres(self) -> np.ndarray:
        """(rows, cols, 2) coarse cell centres, metres."""
        return self._centres

    def cell_of(self, xy: tuple[float, float]) -> tuple[int, int]:
        """The coarse (row, col) of a point (clipped to the grid)."""
        c = int(np.clip((xy[0] - self.grid.xmin_m) // self.cell_m, 0, self.cols - 1))
        r = int(np.clip((xy[1] - self.grid.ymin_m) // self.cell_m, 0, self.rows - 1))
        return r, c

    def mark_visited(self, xy: tuple[float, float]) -> None:
        """The robot's centre is at `xy`: every cell within the visit radius is visited; entering a new cell
        counts one more pass over the cells around it."""
        r, c = self.cell_of(xy)
        n = int(math.ceil(self.config.visit_radius_m / self.cell_m)) + 1
        r0, r1, c0, c1 = max(0, r - n), min(self.rows, r + n + 1), max(0, c - n), min(self.cols, c + n + 1)
        centres = self._centres[r0:r1, c0:c1]
        approach = self.approach_xy[r0:r1, c0:c1]
        near = np.hypot(centres[..., 0] - xy[0], centres[..., 1] - xy[1]) <= self.config.visit_radius_m
        with np.errstate(invalid="ignore"):
            near |= np.hypot(approach[..., 0] - xy[0], approach[..., 1] - xy[1]) <= self.config.reached_m
        near &= self.coverable[r0:r1, c0:c1]
        block = self.visits[r0:r1, c0:c1]
        if (r, c) != self._current:
            block[near] += 1
            self._current = (r, c)
        else:
            block[near & (block == 0)] = 1

    def record_table(self, xy: tuple[float, float], answered: bool, seen: bool = False) -> None:
        """A camera's table answered (or lacked) the ground point `xy`; `seen`: the camera has seen the robot
        near it (its view reaches there, answered or not)."""
        r, c = self.cell_of(xy)
        self.in_view[r, c] |= seen
        if answered:
            self.table_known[r, c] = 1
        elif self.table_known[r, c] == 0:
            self.table_known[r, c] = -1

    def need(self) -> np.ndarray:
        """(rows, cols) how much a visit to each cell is still worth, in [0, 1]."""
        v = self.visits
        need = np.where(v == 0, 1.0, 0.0)
        lacked = (v > 0) & (self.table_known == -1)
        need[lacked] = self.config.revisit_need / v[lacked]
        need[self.table_known == 1] = 0.0
        if self.config.hidden_discount > 0 and (self.table_known != 0).any():
            # Unvisited floor among visited floor no camera answered is likely out of every camera's view
            # too: worth less (the tables can only learn what a camera sees).
            hidden = self.hidden_share()
            unvisited = v == 0
            need[unvisited] *= 1.0 - self.config.hidden_discount * hidden[unvisited]
        return np.where(self.coverable, need, 0.0)

    def hidden_share(self) -> np.ndarray:
        """(rows, cols) share of the asked cells within `hidden_radius_m` that no camera's table answered (0
        where none was asked, and everywhere while no table answered anything: a table that has not learned
        yet says nothing about what its camera sees): floor likely out of every camera's view."""
        if not (self.table_known == 1).any():
            return np.zeros(self.visits.shape)
        k = _disk(self.config.hidden_radius_m / self.cell_m).astype(np.float64)
        asked = ndimage.convolve((self.table_known != 0).astype(np.float64), k, mode="constant")
        # Floor a camera has seen the robot on is in view even while its table cannot answer it yet.
        lacking = (self.table_known == -1) & ~self.in_view
        lacking = ndimage.convolve(lacking.astype(np.float64), k, mode="constant")
        with np.errstate(invalid="ignore", divide="ignore"):
            return np.where(asked > 0, lacking / np.maximum(asked, 1e-9), 0.0)

    def explored_frac(self, region: np.ndarray | None = None) -> float:
        """Fraction of the coverable cells (optionally within a coarse-grid mask) the robot has visited."""
        mask = self.coverable if region is None else self.coverable & region
        n = int(mask.sum())
        return float((self.visits[mask] > 0).sum() / n) if n else 0.0

    def probe_points(self, max_n: int, stamp_ns: int) -> list[tuple[float, float]]:
        """Ground points worth a ground→pixel lookup: visited cells no table has been asked about, oldest
        visit first, then cells the tables lacked when last asked, longest ago first. A cell is first asked
        `probe_delay_s` after it was visited (`stamp_ns`: the sensor time) and asked again `reprobe_s` after
        a table lacked it."""
        visited = (self.visits > 0) & self.coverable
        self._visited_ns[visited & (self._visited_ns < 0)] = stamp_ns
        delay_ns = int(self.config.probe_delay_s * 1e9)
        fresh = visited & (self.table_known == 0) & (self._visited_ns <= stamp_ns - delay_ns)
        again = (self.table_known == -1) & (self._asked_ns <= stamp_ns - int(self.config.reprobe_s * 1e9))
        rr, cc = np.nonzero(fresh)
        order = np.argsort(self._visited_ns[rr, cc], kind="stable")
        r2, c2 = np.nonzero(again)
        order2 = np.argsort(self._asked_ns[r2, c2], kind="stable")
        rr = np.concatenate([rr[order], r2[order2]])[:max_n]
        cc = np.concatenate([cc[order], c2[order2]])[:max_n]
        self._asked_ns[rr, cc] = stamp_ns
        centres = self.centres()
        return [
            (float(centres[r, c, 0]), float(centres[r, c, 1]))
            for r, c in zip(rr[:max_n], cc[:max_n], strict=True)
        ]


class FrontierExplorer:
    """Chooses where to wander next: the reachable cell of greatest utility (see module docstring)."""

    def __init__(
        self,
        grid: OccupancyGrid,
        memory: ExplorationMemory,
        config: WanderConfig,
        planner: PlannerConfig | None = None,
    ) -> None:
        self.grid = grid
        self.memory = memory
        self.config = config
        self.field = CostField(grid, planner)
        self._blacklist: dict[tuple[int, int], int] = {}
        self._gain_kernel = _disk(config.gain_radius_m / memory.cell_m).astype(np.float64)
        self.visits_at_choice = 0  # the chosen cell's visit count when it was chosen

    def blacklist(self, cell: tuple[int, int], stamp_ns: int) -> None:
        """Skip a coarse cell for `blacklist_s` (the robot could not get there)."""
        self._blacklist[cell] = stamp_ns + int(self.config.blacklist_s * 1e9)

    def choose(
        self, pose: tuple[float, float, float], stamp_ns: int, grid: OccupancyGrid | None = None
    ) -> tuple[tuple[int, int], list[tuple[float, float]]] | None:
        """The next coarse cell to visit and the path there; None when nothing reachable is left to explore.
        `grid` overrides the planning grid (e.g. with sonar-seen clutter added)."""
        field = self.field if grid is None or grid is self.grid else CostField(grid, self.field.config)
        if not field.solve((pose[0], pose[1])):
            return None
        need = self.memory.need()
        gain = ndimage.convolve(need, self._gain_kernel, mode="constant")
        if self.config.edge_weight > 0:
            done = ((self.memory.visits > 0) | ~self.memory.coverable).astype(np.float64)
            edge = ndimage.convolve(done, np.ones((3, 3)) / 8.0, mode="constant", cval=1.0)
            gain = gain * (1.0 + self.config.edge_weight * edge)
        rep = self.memory.approach_cell
        has = self.memory.coverable
        cost = np.full(need.shape, np.inf)
        fine_cost = field.cost_m
        cost[has] = fine_cost[rep[has][:, 0], rep[has][:, 1]]
        centres = self.memory.centres()
        bearing = np.arctan2(centres[..., 1] - pose[1], centres[..., 0] - pose[0])
        diff = bearing - pose[2]
        turn = np.abs(np.arctan2(np.sin(diff), np.cos(diff))) / math.pi
        utility = gain * np.exp(-(cost + self.config.turn_cost_m * turn) / self.config.decay_m)
        utility[(need <= 0) | ~np.isfinite(cost) | (cost < self.config.min_cost_m)] = 0.0
        if self.config.lane_every > 0:
            off_lane = (np.arange(utility.shape[0]) % self.config.lane_every) != 0
            # Off-lane cells stay targets only where no lane cell nearby can cover them (beside walls).
            utility[off_lane] *= 0.05
        for cell, until in list(self._blacklist.items()):
            if stamp_ns >= until:
                del self._blacklist[cell]
            else:
                utility[cell] = 0.0
        if not (utility > 0).any():
            return None
        best = np.unravel_index(int(np.argmax(utility)), utility.shape)
        cell = (int(best[0]), int(best[1]))
        path = field.path_to((int(rep[cell][0]), int(rep[cell][1])))
        if path is None:
            return None
        path[0] = (pose[0], pose[1])
        self.visits_at_choice = int(self.memory.visits[cell])
        return cell, path


@dataclass(frozen=True)
class RandomWalkConfig:
    """Random-walk tuning."""

    clear_gap_m: float = 0.5  # turn away when the free gap ahead is below this
    lookahead_m: float = 0.45  # with a map: turn away when the point this far ahead is not traversable
    min_turn_rad: float = math.radians(60)
    max_turn_rad: float = math.radians(180)
    open_min_m: float = 1.5  # with sonar headings given: turn only towards a reading at least this long ...
    # ... picked with a chance growing as range ** this (corridors: along them)
    open_weight_power: float = 2.0


class RandomWalk:
    """Drive straight; on meeting an obstacle (sonar gap or, with a map, inflated walls ahead) turn in place
    by a random angle. Seeded, so runs repeat."""

    def __init__(self, config: RandomWalkConfig, seed: int, v_mps: float, omega_radps: float) -> None:
        self.config = config
        self.rng = np.random.default_rng(seed)
        self.v_mps, self.omega_radps = v_mps, omega_radps
        self._turn_to: float | None = None

    def command(
        self,
        pose: tuple[float, float, float],
        gap_m: float,
        grid: OccupancyGrid | None,
        open_headings: list[tuple[float, float]] | None = None,
    ) -> tuple[float, float]:
        """(v, ω) for this step. With `open_headings` ((heading robot frame, sonar range) pairs) a turn goes
        towards an open direction, the longer the likelier, instead of by a random angle."""
        theta = pose[2]
        if self._turn_to is not None:
            err = wrap_angle(self._turn_to - theta)
            if abs(err) > math.radians(8):
                return 0.0, math.copysign(min(self.omega_radps, 2.0 * abs(err) + 0.2), err)
            self._turn_to = None
        ahead_ok = True
        if grid is not None:
            probe = np.array(
                [
                    [
                        pose[0] + self.config.lookahead_m * math.cos(theta),
                        pose[1] + self.config.lookahead_m * math.sin(theta),
                    ]
                ]
            )
            ahead_ok = bool(grid.is_traversable(probe)[0])
        if gap_m < self.config.clear_gap_m or not ahead_ok:
            self._turn_to = theta + self._turn(open_headings)
            return 0.0, 0.0
        return self.v_mps, 0.0

    def _turn(self, open_headings: list[tuple[float, float]] | None) -> float:
        """The turn (radians) away from what is ahead: a random angle, or towards an open sonar heading."""
        cfg = self.config
        far = [(h, r) for h, r in open_headings or () if r >= cfg.open_min_m]
        if not far:
            return float(self.rng.choice([-1.0, 1.0])) * self.rng.uniform(cfg.min_turn_rad, cfg.max_turn_rad)
        weights = np.array([r for _, r in far]) ** cfg.open_weight_power
        heading = far[int(self.rng.choice(len(far), p=weights / weights.sum()))][0]
        return wrap_angle(heading)


def _disk(radius_cells: float) -> np.ndarray:
    r = max(0, int(math.floor(radius_cells)))
    yy, xx = np.mgrid[-r : r + 1, -r : r + 1]
    return (xx**2 + yy**2) <= radius_cells**2 + 1e-9
