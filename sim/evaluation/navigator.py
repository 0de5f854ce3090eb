"""`intercept eval navigator`: the navigator core driving the lockstep simulator's robot.

What it feeds the core, and what stands in for other parts (stated in the JSON too):
- pose: the simulator's TRUE pose as a converged PoseEstimate (the localizer is evaluated on its own);
- sonar and odometry: the simulator's SIPs (every 100 ms, the sonar ring's real firing sequence);
- goals: each target's lookup is answered with the true ground point (the mapping store is evaluated on
  its own), so this measures planning and driving, not the table.

Scenarios:
- goals: N random goals on free floor reachable on the inflated map (the other robots, parked where they
  start, drawn on it), one after another; success when the
  core raises GOAL_REACHED within 3x the shortest-path time + 20 s; time ratio = time taken / (shortest
  path on the inflated grid / cruise speed).
- wander: exploration for M sim-minutes per world; `stall_events` counts rising edges of the simulated
  robot's stall flag (a collision: the body was driving into a wall, solid, clutter or person).
- coverage: wander for 5 sim-minutes, explore vs random walk from the same start; `coverage_frac` is the
  fraction of camera-visible floor the robot's body (a disc of radius_m) has passed over, of the visible
  floor it could pass over at all (within radius_m of a point its centre can physically reach).
"""

from __future__ import annotations

import concurrent.futures
import json
import math
import multiprocessing
import sys
import time
from dataclasses import replace

import numpy as np
from scipy import ndimage
from scipy.spatial import cKDTree

from schemas.messages import EventKind, LookupReply, PoseEstimate, Target
from schemas.robot_model import robot_model
from services.navigator.core import NavigatorConfig, NavigatorCore
from services.navigator.planner import PlannerConfig, path_length_m, plan
from services.runtime.errors import CommandParser, non_negative_float, non_negative_int, positive_int
from sim.evaluation.stack import BridgePath, stamp_ns

DT_S = 0.1


class LockstepRun:
    """One robot of a simulation driven by a navigator core, one 100 ms tick at a time; `without` leaves
    the world's people and/or its unmapped clutter out (to tell what each costs)."""

    def __init__(
        self, world_name: str, seed: int, config: NavigatorConfig, without: tuple[str, ...] = ()
    ) -> None:
        from sim.simulation import Simulation
        from sim.world import load_world

        world = load_world(world_name)
        if "people" in without:
            world = world.model_copy(update={"people": ()})
        if "unmapped" in without:
            world = world.model_copy(update={"solids": tuple(s for s in world.solids if s.in_prior_map)})
        self.sim = Simulation(world, seed=seed)
        self.robot_id = self.sim.robot_ids[0]
        self.model = robot_model(self.sim.robot(self.robot_id).spec.model)
        self.prior_map = self.sim.world.load_prior_map()
        self.core = NavigatorCore(self.prior_map, self.model, replace(config, robot_id=self.robot_id))
        # Other robots in the world stand still where they start.
        self.bridge = BridgePath(self.robot_id, self.model)
        self.stalls = 0
        self.stalls_people = 0
        self._stalled = False
        self.trajectory: list[tuple[float, float]] = []
        self.motion: list[tuple[float, float, bool]] = []  # per tick: true v m/s, omega rad/s, yielding
        self.table_oracle = None  # ground points (N, 2) -> answered (N,) bool, for table probes

    def use_true_visibility_for_table_probes(self) -> None:
        """Answer the core's table probes from the cameras' true visibility (see `tick`)."""
        cams = [self.sim.renderer(c.id) for c in self.sim.world.cameras]

        def answered(xy: np.ndarray) -> np.ndarray:
            out = np.zeros(len(xy), bool)
            for cam in cams:
                out |= cam.ground_visible(xy)
            return out

        self.table_oracle = answered if cams else None

    @property
    def t_ns(self) -> int:
        """Sim time in ns."""
        return stamp_ns(self.sim.t_s)

    def tick(self) -> list:
        """Advance 100 ms: feed the SIPs and the true pose, step the core, apply its command; its events."""
        sim, rid = self.sim, self.robot_id
        sim.step(DT_S)
        for odom, sonar in self.bridge.messages(sim):
            self.core.on_odom(odom)
            if sonar is not None:
                self.core.on_sonar(sonar)
        x, y, th = sim.true_pose(rid)
        self.trajectory.append((x, y))
        self.core.on_pose(
            PoseEstimate(
                stamp_ns=self.t_ns,
                robot_id=rid,
                map_id=self.prior_map.name,
                x_m=x,
                y_m=y,
                theta_rad=th,
                covariance=(1e-4, 0, 0, 0, 1e-4, 0, 0, 0, 1e-4),
                converged=True,
                confidence=1.0,
                n_particles=0,
            )
        )
        if self.table_oracle is not None and self.bridge.seq % 10 == 0:
            # Stand-in for the mapping store's answers to the navigator's ground->pixel probes: a visited
            # point is answered when some camera truly sees it (a store that learned from that visit).
            for xy in self.core.table_probes(20):
                self.core.on_table_answer(xy, bool(self.table_oracle(np.asarray([xy]))[0]))
        result = self.core.step(self.t_ns)
        sim.set_command(rid, result.command.v_mps, result.command.omega_radps)
        body = sim.robot(rid)
        self.motion.append((body.v_mps, body.omega_radps, self.core.yielding))
        stalled = sim.robot(rid).stalled
        if stalled and not self._stalled:
            self.stalls += 1
            from sim.geometry import circles_clearance_m

            if circles_clearance_m(x, y, sim.people_circles()) < sim.scene.clearance_m(x, y):
                self.stalls_people += 1  # a person walked into the robot's way (people do not avoid it)
        self._stalled = stalled
        return result.events

    def give_goal(self, target_id: str, xy: tuple[float, float]) -> None:
        """A target whose lookup the true ground point answers."""
        target = Target(
            stamp_ns=self.t_ns, target_id=target_id, cam_id="truth", pixel=(0.0, 0.0), source="cli"
        )
        request = self.core.on_target(target)
        assert request is not None
        self.core.on_lookup_reply(
            target,
            LookupReply(
                stamp_ns=self.t_ns,
                cam_id="truth",
                direction="pixel_to_ground",
                query=(0.0, 0.0),
                known=True,
                point=xy,
                uncertainty=0.0,
                method="truth",
            ),
        )


def eval_goals(world: str, n_goals: int, seed: int, config: NavigatorConfig) -> dict:
    """Drive to n random reachable goals in turn."""
    run = LockstepRun(world, seed, replace(config, wander="off"))
    rng = np.random.default_rng([seed, 8])
    shortest_cfg = PlannerConfig(clearance_weight=0.0)
    xmin, ymin, xmax, ymax = run.prior_map.bounds()
    # The other robots stand where they start: a goal is reachable only where the inflated map keeps its
    # clearance from their bodies too (until session 4 goals were drawn inside a parked robot's body).
    parked = [
        (*run.sim.true_pose(rid)[:2], run.sim.robot(rid).model.radius_m + run.core.grid.inflation_m)
        for rid in run.sim.robot_ids
        if rid != run.robot_id
    ]
    reached, ratios, outcomes = 0, [], []
    for _ in range(3):
        run.tick()
    for k in range(n_goals):
        x0, y0, _ = run.sim.true_pose(run.robot_id)
        for _ in range(1000):
            gx, gy = float(rng.uniform(xmin, xmax)), float(rng.uniform(ymin, ymax))
            if not run.core.grid.is_traversable(np.array([[gx, gy]]))[0] or not run.sim.is_free(gx, gy):
                continue
            if any(math.hypot(gx - px, gy - py) < keep for px, py, keep in parked):
                continue
            if math.hypot(gx - x0, gy - y0) < 1.0:
                continue
            shortest = plan(run.core.grid, (x0, y0), (gx, gy), shortest_cfg)
            if shortest is not None:
                break
        else:
            raise RuntimeError(f"no reachable goal found in world {world!r}")
        ideal_s = path_length_m(shortest) / run.model.cruise_vel_mps
        budget_s = 3.0 * ideal_s + 20.0
        run.give_goal(f"g{k}", (gx, gy))
        t0 = run.sim.t_s
        outcome = "timeout"
        while run.sim.t_s - t0 < budget_s:
            kinds = [e.kind for e in run.tick()]
            if EventKind.GOAL_REACHED in kinds:
                outcome = "reached"
                break
            if EventKind.GOAL_ABORTED in kinds or EventKind.GOAL_REJECTED in kinds:
                outcome = "aborted"
                break
        took = run.sim.t_s - t0
        outcomes.append(outcome)
        if outcome == "reached":
            reached += 1
            ratios.append(took / ideal_s)
        else:
            run.core.on_target(
                Target(
                    stamp_ns=run.t_ns,
                    target_id=f"g{k}",
                    cam_id="truth",
                    pixel=(0.0, 0.0),
                    source="cli",
                    cancel=True,
                )
            )
            for _ in range(10):
                run.tick()
    return {
        "goal_world": world,
        "goals": n_goals,
        "goal_success_frac": reached / n_goals,
        "time_ratio_median": float(np.median(ratios)) if ratios else None,
        "time_ratio_p90": float(np.percentile(ratios, 90)) if ratios else None,
        "goal_outcomes": {o: outcomes.count(o) for o in sorted(set(outcomes))},
        "goal_stall_events": run.stalls,
        "goal_stall_events_people": run.stalls_people,
    }


def eval_wander(
    worlds: list[str], minutes_each: float, seed: int, config: NavigatorConfig, without: tuple[str, ...] = ()
) -> dict:
    """Explore each world for `minutes_each` sim-minutes; count stalls."""
    stalls: dict[str, int] = {}
    people: dict[str, int] = {}
    explored: dict[str, float] = {}
    for world in worlds:
        run = LockstepRun(world, seed, replace(config, wander="explore"), without)
        for _ in range(int(round(minutes_each * 60 / DT_S))):
            run.tick()
        stalls[world] = run.stalls
        people[world] = run.stalls_people
        explored[world] = round(run.core.explored_frac(), 3)
    return {
        "stall_events": sum(stalls.values()),
        "stall_events_by_world": stalls,
        "stall_events_people": sum(people.values()),
        "wander_minutes": minutes_each * len(worlds),
        "explored_frac_by_world": explored,
    }


def visible_floor(
    run: LockstepRun, cell_m: float = 0.1, centre_clearance_m: float | None = None
) -> tuple[np.ndarray, np.ndarray, tuple[float, float]]:
    """(visible & coverable mask, the grid's cell centres, origin) over the map bounds. Coverable: within
    radius_m of a point the robot's centre can be at (clearance ≥ radius_m, or `centre_clearance_m`)."""
    xmin, ymin, xmax, ymax = run.prior_map.bounds()
    xs = np.arange(xmin + cell_m / 2, xmax, cell_m)
    ys = np.arange(ymin + cell_m / 2, ymax, cell_m)
    gx, gy = np.meshgrid(xs, ys)
    pts = np.stack([gx.ravel(), gy.ravel()], axis=1)
    visible = np.zeros(len(pts), bool)
    for cam in run.sim.world.cameras:
        visible |= run.sim.renderer(cam.id).ground_visible(pts)
    radius = run.model.radius_m
    centre_ok = np.array([run.sim.is_free(float(x), float(y), run.robot_id) for x, y in pts])
    if centre_clearance_m is not None:
        centre_ok &= np.array(
            [run.sim.scene.clearance_m(float(x), float(y)) >= centre_clearance_m for x, y in pts]
        )
    k = int(math.ceil(radius / cell_m))
    yy, xx = np.mgrid[-k : k + 1, -k : k + 1]
    disk = (xx**2 + yy**2) * cell_m**2 <= radius**2
    reachable = ndimage.binary_dilation(centre_ok.reshape(gx.shape), structure=disk).ravel()
    return (visible & reachable).reshape(gx.shape), pts.reshape(*gx.shape, 2), (xmin, ymin)


def covered_mask(
    trajectory: list[tuple[float, float]],
    shape: tuple[int, int],
    origin: tuple[float, float],
    radius_m: float,
    cell_m: float = 0.1,
) -> np.ndarray:
    """Cells whose centre the body (a disc of radius_m) has passed over: within radius_m of some point of
    the trajectory (sampled every 100 ms, at most 4 cm apart at cruise speed), the same test `visible_floor`
    uses for what a body could pass over at all."""
    rows, cols = shape
    gx, gy = np.meshgrid(
        origin[0] + (np.arange(cols) + 0.5) * cell_m, origin[1] + (np.arange(rows) + 0.5) * cell_m
    )
    if not trajectory:
        return np.zeros(shape, bool)
    dist, _ = cKDTree(np.asarray(trajectory)).query(np.stack([gx.ravel(), gy.ravel()], axis=1))
    return (dist <= radius_m).reshape(shape)


def time_profile(motion: list[tuple[float, float, bool]], dt_s: float = DT_S) -> dict:
    """Where the time went, from the true body velocities per tick: driving (|v| ≥ 0.05 m/s), turning in
    place (slower, |ω| ≥ 0.1 rad/s), standing (the rest; `standing_yield_frac`: while the core yielded);
    the distance driven and the mean speed."""
    if not motion:
        return {}
    m = np.asarray(motion, dtype=np.float64)
    v, w, y = np.abs(m[:, 0]), np.abs(m[:, 1]), m[:, 2] > 0
    driving = v >= 0.05
    turning = ~driving & (w >= 0.1)
    standing = ~driving & ~turning
    n = len(m)
    return {
        "driving_frac": round(float(driving.sum() / n), 3),
        "turning_in_place_frac": round(float(turning.sum() / n), 3),
        "standing_frac": round(float(standing.sum() / n), 3),
        "standing_yield_frac": round(float((standing & y).sum() / n), 3),
        "distance_m": round(float(v.sum() * dt_s), 1),
        "mean_speed_mps": round(float(v.mean()), 3),
    }


def eval_coverage(
    world: str, minutes: float, seed: int, config: NavigatorConfig, without: tuple[str, ...] = ()
) -> dict:
    """Visible-floor coverage after `minutes` of exploration, and of a random walk from the same start."""
    out: dict = {"coverage_world": world, "coverage_minutes": minutes}
    for mode in ("explore", "random"):
        run = LockstepRun(world, seed, replace(config, wander=mode), without)
        run.use_true_visibility_for_table_probes()
        target, _, origin = visible_floor(run)
        at_margin, _, _ = visible_floor(run, centre_clearance_m=run.core.grid.inflation_m)
        for _ in range(int(round(minutes * 60 / DT_S))):
            run.tick()
        cov = covered_mask(run.trajectory, target.shape, origin, run.model.radius_m)
        name = "coverage_frac" if mode == "explore" else "coverage_frac_random_walk"
        out[name] = round(float((cov & target).sum() / max(1, target.sum())), 4)
        out[name + "_at_margin"] = round(float((cov & at_margin).sum() / max(1, at_margin.sum())), 4)
        out[f"{'coverage' if mode == 'explore' else 'random_walk'}_stall_events"] = run.stalls
        out[f"{'coverage' if mode == 'explore' else 'random_walk'}_time_profile"] = time_profile(run.motion)
    out["visible_floor_m2"] = round(float(target.sum()) * 0.01, 2)
    out["visible_floor_at_margin_m2"] = round(float(at_margin.sum()) * 0.01, 2)
    return out


def eval_coverage_seeds(
    world: str, minutes: float, seeds: list[int], config: NavigatorConfig, jobs: int, without: tuple[str, ...]
) -> dict:
    """`eval_coverage` on each seed (in `jobs` processes): the figures per seed, their mean and minimum."""
    args = [(world, minutes, s, replace(config, seed=s), without) for s in seeds]
    if jobs <= 1:
        runs = [eval_coverage(*a) for a in args]
    else:
        ctx = multiprocessing.get_context("spawn")
        with concurrent.futures.ProcessPoolExecutor(max_workers=jobs, mp_context=ctx) as pool:
            runs = [f.result() for f in [pool.submit(eval_coverage, *a) for a in args]]
    out: dict = {"coverage_world": world, "coverage_minutes": minutes, "coverage_seeds": seeds}
    for name in ("coverage_frac", "coverage_frac_random_walk", "coverage_frac_at_margin"):
        values = [r[name] for r in runs]
        out[name] = round(float(np.mean(values)), 4)
        out[name + "_min"] = min(values)
        out[name + "_by_seed"] = values
    out["coverage_seeds_at_least_0_90"] = sum(r["coverage_frac"] >= 0.90 for r in runs)
    out["coverage_stall_events"] = sum(r["coverage_stall_events"] for r in runs)
    out["random_walk_stall_events"] = sum(r["random_walk_stall_events"] for r in runs)
    out["visible_floor_m2"] = runs[0]["visible_floor_m2"]
    return out


def main(argv: list[str]) -> int:
    """`intercept eval navigator`: goals, wander and coverage on the lockstep simulator."""
    ap = CommandParser(prog="intercept eval navigator", description=__doc__.split("\n\n")[0])
    ap.add_argument(
        "--world",
        default="acceptance",
        help="a world for every scenario, or 'acceptance': goals on office, wander on "
        "paper+office+hall, coverage on paper",
    )
    ap.add_argument("--goals", type=non_negative_int, default=50, help="number of random goals")
    ap.add_argument(
        "--wander-minutes", type=non_negative_float, default=30.0, help="total sim-minutes of wander"
    )
    ap.add_argument("--coverage-minutes", type=non_negative_float, default=5.0)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument(
        "--coverage-seeds",
        type=positive_int,
        default=1,
        help="coverage on this many seeds (seed, seed+1, ...): coverage_frac is then their mean, with "
        "_min, _by_seed and coverage_seeds_at_least_0_90 beside it",
    )
    ap.add_argument(
        "--jobs", type=positive_int, default=1, help="coverage seeds run in this many processes at once"
    )
    ap.add_argument(
        "--without",
        choices=["people", "unmapped"],
        action="append",
        default=[],
        help="leave the world's people, or its clutter the prior map lacks, out (repeatable; coverage and "
        "wander): what each costs",
    )
    ap.add_argument(
        "--only",
        choices=["goals", "wander", "coverage"],
        action="append",
        help="run only these scenarios (repeatable)",
    )
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    args = ap.parse_args(argv)
    if args.world == "acceptance":
        goal_world, wander_worlds, coverage_world = "office", ["paper", "office", "hall"], "paper"
    else:
        goal_world, wander_worlds, coverage_world = args.world, [args.world], args.world
    only = set(args.only or ["goals", "wander", "coverage"])
    config = NavigatorConfig(seed=args.seed)
    t0 = time.monotonic()
    report: dict = {
        "peer": "random walk (same core, wander=random) for coverage; shortest path on the inflated map at "
        "cruise speed for time",
        "pose_source": "simulator true pose (localizer not in the loop)",
        "goal_source": "true ground point (mapping store not in the loop)",
        "table_probe_source": "coverage: true camera visibility of visited points (mapping store stand-in)",
    }
    without = tuple(sorted(set(args.without)))
    if without:
        report["without"] = list(without)  # goals are drawn on the world as it is
    if "goals" in only:
        report |= eval_goals(goal_world, args.goals, args.seed, config)
    if "wander" in only:
        report |= eval_wander(
            wander_worlds, args.wander_minutes / len(wander_worlds), args.seed, config, without
        )
    if "coverage" in only:
        if args.coverage_seeds > 1:
            seeds = list(range(args.seed, args.seed + args.coverage_seeds))
            report |= eval_coverage_seeds(
                coverage_world, args.coverage_minutes, seeds, config, args.jobs, without
            )
        else:
            report |= eval_coverage(coverage_world, args.coverage_minutes, args.seed, config, without)
    report["wall_s"] = round(time.monotonic() - t0, 1)
    if args.json:
        print(json.dumps(report))
    else:
        for k, v in report.items():
            print(f"{k}: {v}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
