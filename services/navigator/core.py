"""The navigator's core: targets → goals → plans → velocity commands, one robot, no bus and no clock.

Inputs are bus messages (pose, sonar, odometry, e-stop, targets, coverage) and lookup replies; time is
taken from their stamps. Each `step(stamp_ns)` runs the FSM (see fsm.py) once and returns the command, the
published state, any events and the lookups to ask. Targets become goals in two halves: `on_target` returns
the lookup request the adapter must ask the mapping store, and `on_lookup_reply` consumes the answer (or its
absence).

A goal is refined as the robot drives: every `refine_period_s` the target's pixel is asked again (the table
keeps learning, mostly around the robot). A *provisional* answer — the table's extrapolation beyond what it
covers — is accepted as a provisional goal: the robot drives towards it, and on arrival waits up to
`provisional_settle_s` for the table to cover the pixel (the robot is now where the camera sees it) and
follows the firm answer; if none comes, the provisional point counts as reached, and the event says so.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Literal

import numpy as np

from schemas.messages import (
    EStop,
    EventKind,
    Goal,
    LookupReply,
    LookupRequest,
    NavigatorState,
    NavMode,
    Odometry,
    PoseEstimate,
    Sonar,
    Target,
    VelocityCommand,
)
from schemas.prior_map import PriorMap
from schemas.robot_model import RobotModel
from services.navigator.avoid import (
    AvoidConfig,
    SonarPicture,
    avoid,
    guard,
    map_guard,
    to_world,
    watch_gap,
)
from services.navigator.fsm import reported_mode, select_behaviour
from services.navigator.grid import FaceDistance, OccupancyGrid, rasterize
from services.navigator.planner import PlannerConfig, plan, remaining_m
from services.navigator.pursuit import Limits, PursuitConfig, VelocityLimiter, drop_passed, pursue
from services.navigator.sweep import SweepExplorer
from services.navigator.wander import (
    ExplorationMemory,
    RandomWalk,
    RandomWalkConfig,
    WanderConfig,
)

WanderMode = Literal["explore", "random", "off"]


@dataclass(frozen=True)
class NavigatorConfig:
    """Navigator tuning; every field has a default that runs."""

    robot_id: str = "r1"
    grid_resolution_m: float = 0.1
    inflation_margin_m: float = 0.1  # added to the robot radius
    goal_tolerance_m: float = 0.1
    wander: WanderMode = "explore"
    progress_m: float = 0.15  # remaining distance must shrink by this much ...
    blocked_s: float = 3.0  # ... within this long, or the plan counts as blocked
    avoid_blocked_s: float = 1.5  # the way ahead shut this long also counts as blocked
    leave_check_m: float = 0.5  # a wander path from a grid with less clutter must keep off it this far
    max_replans: int = 24  # blocked replans (net of progress made since) before a goal is aborted: a robot or
    # person in a corridor moves on within a minute; giving up after 8 (~30 s) lost office targets
    stale_s: float = 1.0  # no sonar or pose this long: stop
    clutter_range_m: float = 1.5  # sonar hits this close that the map does not explain are clutter ...
    clutter_memory_s: float = 20.0  # ... remembered this long for replanning
    clutter_persist_s: float = 1.5  # a cell hit over this long is static clutter, not a passer-by ...
    clutter_static_s: float = 300.0  # ... and is remembered this long since it was last confirmed
    stall_backoff_s: float = 1.0  # after a wheel stall, do not drive for this long
    refine_period_s: float = 2.0  # ask the active goal's pixel again this often
    accept_provisional: bool = True  # drive to the table's extrapolation while it does not cover the pixel
    provisional_settle_s: float = 8.0  # at a provisional goal, wait this long for a firm answer
    hold_s: float = 90.0  # a target the table cannot answer yet is kept this long, asked again every
    # refine_period_s, while the wander favours the floor its camera has seen the robot on (0: rejected at once)
    seed: int = 0
    planner: PlannerConfig = field(default_factory=PlannerConfig)
    pursuit: PursuitConfig = field(default_factory=PursuitConfig)
    avoid: AvoidConfig = field(default_factory=AvoidConfig)
    explore: WanderConfig = field(default_factory=WanderConfig)
    random_walk: RandomWalkConfig = field(default_factory=RandomWalkConfig)


@dataclass(frozen=True)
class NavEvent:
    """An event for the adapter to publish (fields as in schemas.messages.Event)."""

    kind: EventKind
    text: str
    severity: Literal["info", "warning", "alarm"] = "info"
    cam_id: str | None = None
    target_id: str | None = None
    track_id: int | None = None
    pixel: tuple[float, float] | None = None
    ground: tuple[float, float] | None = None


@dataclass(frozen=True)
class StepResult:
    """One control step's output."""

    command: VelocityCommand
    state: NavigatorState
    events: list[NavEvent]
    lookups: list[tuple[Target, LookupRequest]] = field(default_factory=list)  # ask, then on_lookup_reply


@dataclass
class _HeldTarget:
    target: Target
    since_ns: int
    asked_ns: int
    reason: str


@dataclass
class _ActiveGoal:
    goal: Goal
    track_id: int | None
    target: Target
    path: list[tuple[float, float]] | None = None
    refine_ns: int = 0
    settle_until_ns: int | None = None
    replan: bool = True
    replans: int = 0
    best_remaining_m: float = math.inf
    progress_ns: int = 0


class NavigatorCore:
    """One robot's navigator: Avoid Obstacles, Wander and Approach Goal over a prior map."""

    def __init__(self, prior_map: PriorMap, robot: RobotModel, config: NavigatorConfig | None = None) -> None:
        self.config = config = config or NavigatorConfig()
        self.robot = robot
        self.prior_map = prior_map
        self.grid: OccupancyGrid = rasterize(
            prior_map, config.grid_resolution_m, robot.radius_m + config.inflation_margin_m
        )
        self.limits = Limits.from_robot(robot)
        self.limiter = VelocityLimiter(self.limits)
        self.sonar = SonarPicture(robot, config.avoid, prior_map.segments())
        # The map's faces, interior walls (lines on the map, built thick) as thick as the lanes take them.
        self._face_distance = FaceDistance(prior_map, config.explore.lane_wall_extra_m)
        self.memory = ExplorationMemory(self.grid, config.explore)
        self.explorer = SweepExplorer(
            self.grid,
            self.memory,
            config.explore,
            robot.radius_m + config.explore.lane_margin_m,
            config.planner,
            prior_map,
        )
        self.random_walk = RandomWalk(
            config.random_walk, config.seed, self.limits.v_mps, self.limits.omega_radps
        )
        self.pose: tuple[float, float, float] | None = None
        self.localized = False
        self.estop_engaged = False
        self.estop_button = False
        self.stalled = False
        self._now_ns = 0
        self._pose_ns: int | None = None
        self._sonar_ns: int | None = None
        self._goal: _ActiveGoal | None = None
        self._held: _HeldTarget | None = None
        self._pending: dict[str, Target] = {}
        self._events: list[NavEvent] = []
        self._clutter: list[tuple[int, np.ndarray]] = []
        self._static_clutter: dict[int, tuple[int, tuple[float, float]]] = {}  # cell -> (confirmed ns, point)
        self._blocked_since_ns: int | None = None
        self._backoff_until_ns = 0
        self._backoff_v = 0.0
        self._yield_until_ns = 0
        self._wander_cell: tuple[int, int] | None = None
        self._wander_path: list[tuple[float, float]] | None = None
        self._wander_ns = 0
        self._wander_best = math.inf
        self._wander_progress_ns = 0
        self._uturn_checked: tuple | None = None  # the lane run whose end was looked at for a U-turn
        self._uturn_start: tuple[float, float] | None = None  # slow down to the arc's speed before here
        self._uturn_radius_m = 0.0
        self.ever_visited = np.zeros_like(self.memory.visits, dtype=bool)
        self.stall_count = 0
        self.yielding = False  # the last step held the robot still for something approaching

    # ------------------------------------------------------------------------------------------ inputs

    def _seen(self, stamp_ns: int) -> None:
        self._now_ns = max(self._now_ns, stamp_ns)

    def on_pose(self, msg: PoseEstimate) -> None:
        """The localizer's estimate; marks the floor under a converged pose as visited."""
        if msg.robot_id != self.config.robot_id:
            return
        self._seen(msg.stamp_ns)
        self.pose = (msg.x_m, msg.y_m, msg.theta_rad)
        self._pose_ns = msg.stamp_ns
        self.localized = msg.converged
        if self.localized:
            self.memory.mark_visited((msg.x_m, msg.y_m))
            self.ever_visited |= self.memory.visits > 0

    def on_sonar(self, msg: Sonar) -> None:
        """New sonar readings; while localized, unmapped close hits are remembered as clutter."""
        if msg.robot_id != self.config.robot_id:
            return
        self._seen(msg.stamp_ns)
        self._sonar_ns = msg.stamp_ns
        self.sonar.update(msg, self.pose if self.localized else None)
        if self.localized and self.pose is not None:
            pts = []
            for i, r in msg.ranges_m.items():
                unit = self.sonar._units.get(i)
                if unit is None or r >= min(self.config.clutter_range_m, 0.98 * msg.max_range_m):
                    continue
                if self.sonar.explained(i):
                    continue  # a wall of the map
                pts.append(
                    (unit.x_m + r * math.cos(unit.heading_rad), unit.y_m + r * math.sin(unit.heading_rad))
                )
            if pts:
                world = to_world(np.asarray(pts), self.pose)
                unexplained = self.grid.clearance_at(world) > 0.15
                if unexplained.any():
                    self._clutter.append((msg.stamp_ns, world[unexplained]))

    def on_odom(self, msg: Odometry) -> None:
        """Odometry: wheel stalls and the robot's own e-stop button."""
        if msg.robot_id != self.config.robot_id:
            return
        self._seen(msg.stamp_ns)
        stalled = msg.left_stall or msg.right_stall
        if stalled and not self.stalled:
            self.stall_count += 1
            self._backoff_until_ns = msg.stamp_ns + int(self.config.stall_backoff_s * 1e9)
            self._backoff_v = self._away_from_contact()
            self._mark_blocked(msg.stamp_ns)
        self.stalled = stalled
        self.estop_button = msg.estop_pressed

    def on_estop(self, msg: EStop) -> None:
        """E-stop engaged/released for this robot or all robots; engaging aborts the goal."""
        if msg.robot_id not in ("*", self.config.robot_id):
            return
        self._seen(msg.stamp_ns)
        if msg.engaged and not self.estop_engaged and self._goal is not None:
            self._abort(f"e-stop engaged by {msg.source}" + (f": {msg.reason}" if msg.reason else ""))
        self.estop_engaged = msg.engaged

    def on_target(self, msg: Target) -> LookupRequest | None:
        """A target: returns the pixel→ground lookup to ask (None for a cancel or another robot's target)."""
        if msg.robot_id is not None and msg.robot_id != self.config.robot_id:
            return None
        self._seen(msg.stamp_ns)
        if msg.cancel:
            self._pending.pop(msg.target_id, None)
            held = self._held
            if held is not None and (
                held.target.target_id == msg.target_id
                or (msg.track_id is not None and held.target.track_id == msg.track_id)
            ):
                self._drop_held(f"cancelled by {msg.source.value}")
            if self._goal is not None and (
                self._goal.goal.target_id == msg.target_id or self._same_track(msg)
            ):
                self._abort(f"cancelled by {msg.source.value}")
            return None
        self._pending[msg.target_id] = msg
        return LookupRequest(
            stamp_ns=msg.stamp_ns, cam_id=msg.cam_id, direction="pixel_to_ground", point=msg.pixel
        )

    def on_lookup_reply(self, target: Target, reply: LookupReply | None, failure: str = "") -> None:
        """The mapping store's answer for a target (None when it did not answer; `failure` says why)."""
        if self._pending.pop(target.target_id, None) is None:
            return  # cancelled meanwhile
        update = self._goal is not None and (
            self._same_track(target) or self._goal.goal.target_id == target.target_id
        )
        usable = (
            reply is not None
            and reply.point is not None
            and (reply.known or (reply.provisional and self.config.accept_provisional))
        )
        if not usable:
            if update:
                return  # a moving target's one bad lookup: keep going to its last known place
            if reply is None and self._held is not None and self._held.target.target_id == target.target_id:
                return  # one unanswered re-ask: keep holding
            why = failure or "no answer from the mapping store"
            if reply is not None and not reply.known:
                why = reply.reason or f"camera {target.cam_id}'s table does not cover pixel {target.pixel}"
                if reply.learnable:
                    why = self._hold(target, why, reply.seen_near)
                    if not why:
                        return
            self._forget_held(target)
            self._reject(target, why)
            return
        assert reply is not None and reply.point is not None
        self._forget_held(target)
        provisional = not reply.known
        if update and provisional and self._goal is not None and not self._goal.goal.provisional:
            return  # keep the firm answer we have
        x, y = reply.point
        if not self.grid.is_traversable(np.array([[x, y]]))[0]:
            snapped = self.grid.nearest_traversable((x, y), self.config.planner.snap_m)
            if snapped is None:
                if not update:
                    self._reject(
                        target,
                        f"ground point ({x:.2f}, {y:.2f}) m is not reachable free floor",
                        ground=(x, y),
                    )
                return
            x, y = snapped
        goal = Goal(
            target_id=target.target_id,
            cam_id=target.cam_id,
            pixel=target.pixel,
            x_m=x,
            y_m=y,
            uncertainty_m=reply.uncertainty or 0.0,
            method=reply.method or "default",
            provisional=provisional,
        )
        if update and self._goal is not None:
            g = self._goal
            moved = math.hypot(goal.x_m - g.goal.x_m, goal.y_m - g.goal.y_m)
            g.goal, g.target = goal, target
            if not provisional:
                g.settle_until_ns = None
            if moved > self.config.goal_tolerance_m / 2 or g.path is None:
                g.replan = True
                g.best_remaining_m = math.inf
            return
        if self.localized and self.pose is not None and self._plan_to(goal) is None:
            self._reject(target, f"no path from the robot to ({x:.2f}, {y:.2f}) m", ground=(x, y))
            return
        if self._goal is not None:
            self._abort(f"superseded by target {target.target_id}")
        self._goal = _ActiveGoal(
            goal=goal,
            track_id=target.track_id,
            target=target,
            progress_ns=self._now_ns,
            refine_ns=self._now_ns,
        )
        text = f"goal ({x:.2f}, {y:.2f}) m from camera {target.cam_id} pixel {target.pixel}"
        if provisional:
            text += f" (provisional ±{goal.uncertainty_m:.2f} m: {reply.reason})"
        if not self.localized:
            text += "; waiting for the localizer to converge"
        self._events.append(
            NavEvent(
                EventKind.GOAL_ACCEPTED,
                text,
                cam_id=target.cam_id,
                target_id=target.target_id,
                track_id=target.track_id,
                pixel=target.pixel,
                ground=(x, y),
            )
        )

    def on_table_answer(self, xy: tuple[float, float], answered: bool, seen: bool = False) -> None:
        """A camera's ground→pixel answer for an exploration probe point: did its table answer it, and has the
        camera seen the robot near it (`LookupReply.seen`)?"""
        self.memory.record_table(xy, answered, seen)

    # ------------------------------------------------------------------------------------------ held targets
    def _hold(self, target: Target, why: str, seen_near: tuple[tuple[float, float], ...] = ()) -> str:
        """Keep a target the table cannot answer yet (returns ""); when holding is off or its time is up, the
        reason to reject it."""
        hold_ns = int(self.config.hold_s * 1e9)
        h = self._held
        same_track = (
            h is not None
            and target.track_id is not None
            and h.target.track_id == target.track_id
            and h.target.cam_id == target.cam_id
        )
        if h is not None and (h.target.target_id == target.target_id or same_track):
            h.target, h.reason = target, why  # a moving target keeps its time held
            self._focus(seen_near)
            return "" if self._now_ns - h.since_ns < hold_ns else self._hold_over(why)
        if hold_ns <= 0:
            return why
        if h is not None:
            self._drop_held(f"superseded by target {target.target_id}")
        if self._goal is not None and not self._same_track(target):
            self._abort(f"superseded by target {target.target_id}")
        self._held = _HeldTarget(target, self._now_ns, self._now_ns, why)
        self._focus(seen_near)
        text = (
            f"camera {target.cam_id} cannot answer pixel {target.pixel} yet ({why}): kept up to "
            f"{self.config.hold_s:.0f} s while the robot explores where that camera has seen it"
        )
        self._target_event(EventKind.GOAL_HELD, target, text, severity="info")
        return ""

    def _focus(self, seen_near: tuple[tuple[float, float], ...]) -> None:
        """Where the held target's camera saw the robot nearest the target's pixel: the sweep goes there."""
        focus = np.asarray(seen_near, dtype=float).reshape(-1, 2)
        if len(focus) != len(self.memory.focus) or not np.allclose(focus, self.memory.focus):
            self.memory.focus = focus
            self._wander_path = None  # choose again now

    def _hold_over(self, why: str) -> str:
        return f"{why}; still so after {self.config.hold_s:.0f} s of learning"

    def _release_held(self) -> _HeldTarget | None:
        h, self._held = self._held, None
        self._focus(())
        return h

    def _forget_held(self, target: Target) -> None:
        """The held target was answered (or refused for good): no longer held."""
        if self._held is not None and self._held.target.target_id == target.target_id:
            self._release_held()

    def _drop_held(self, why: str) -> None:
        h = self._release_held()
        if h is None:
            return
        self._pending.pop(h.target.target_id, None)
        self._target_event(EventKind.GOAL_ABORTED, h.target, why)

    def _held_lookups(self, now: int) -> list[tuple[Target, LookupRequest]]:
        """Ask the held target's pixel again every `refine_period_s`; reject it when its time is up."""
        h = self._held
        if h is None or h.target.target_id in self._pending:
            return []
        if now - h.since_ns >= self.config.hold_s * 1e9:
            self._release_held()
            self._reject(h.target, self._hold_over(h.reason))
            return []
        if now - h.asked_ns < self.config.refine_period_s * 1e9:
            return []
        h.asked_ns = now
        self._pending[h.target.target_id] = h.target
        t = h.target
        return [(t, LookupRequest(stamp_ns=now, cam_id=t.cam_id, direction="pixel_to_ground", point=t.pixel))]

    @property
    def held(self) -> Target | None:
        """The target kept while its camera's table learns (None when none is)."""
        return None if self._held is None else self._held.target

    def table_probes(self, max_n: int) -> list[tuple[float, float]]:
        """Ground points worth asking the cameras' tables about: visited a few seconds ago and not asked yet,
        or lacked when last asked a while ago (the tables keep learning)."""
        return self.memory.probe_points(max_n, self._now_ns)

    @property
    def goal(self) -> Goal | None:
        """The current goal."""
        return None if self._goal is None else self._goal.goal

    # ------------------------------------------------------------------------------------------ step

    def step(self, stamp_ns: int) -> StepResult:
        """Run the FSM once at `stamp_ns` (sensor time); returns the command, state and new events."""
        self._seen(stamp_ns)
        now = self._now_ns
        fresh = (
            self._sonar_ns is not None
            and now - self._sonar_ns <= self.config.stale_s * 1e9
            and self._pose_ns is not None
            and now - self._pose_ns <= self.config.stale_s * 1e9
        )
        wander_on = self.config.wander != "off"
        behaviour = select_behaviour(
            self.estop_engaged or self.estop_button, self._goal is not None, self.localized, wander_on, fresh
        )
        path: list[tuple[float, float]] = []
        avoiding = self.yielding = False
        if behaviour in (NavMode.ESTOP, NavMode.IDLE) or self.pose is None:
            self.limiter.reset(now)
            v, w = 0.0, 0.0
        else:
            if behaviour is NavMode.APPROACH:
                v, w, path = self._approach(now)
                if self._goal is None:  # reached or aborted this step
                    behaviour = NavMode.WANDER if wander_on else NavMode.IDLE
            if behaviour is NavMode.WANDER:
                v, w, path = self._wander(now)
            elif behaviour is NavMode.IDLE:
                v, w = 0.0, 0.0
            front, front_mapped = self.sonar.points_mapped(now)
            watched = watch_gap(front[~front_mapped], self.robot, self.config.avoid)  # walls do not walk
            closing = self.sonar.closing_mps(watched, now, self.limiter.v_mps, self.limiter.omega_radps)
            avoid_cfg = self.config.avoid
            if behaviour is NavMode.WANDER and self.explorer.on_lane(self._wander_cell):
                avoid_cfg = replace(
                    avoid_cfg,
                    mapped_influence_m=avoid_cfg.lane_mapped_influence_m,
                    # On a U-turn (checked against the exact wall distance) the room to a mapped wall is
                    # to the body's circle: the corridor's square corners stopped it short of the lane end.
                    mapped_disc=self.config.explore.uturn_mapped_disc and self._uturn_start is not None,
                )
            result = avoid(
                v,
                w,
                front,
                self.robot,
                avoid_cfg,
                turn_when_blocked=False,
                closing_mps=closing,
                mapped=front_mapped,
            )
            avoiding = result.limiting
            blocked = result.blocked
            if blocked and not self.config.explore.uturn_mapped_blocks and self._on_uturn(behaviour):
                # A U-turn is checked against the map's exact walls: only what the map does not show
                # blocks it (by the wall it had counted as blocked and shut the new lane's first 0.6 m
                # for two minutes: 4 of the 9 blocks in a 5-minute paper run).
                blocked = avoid(0.0, 0.0, front[~front_mapped], self.robot, avoid_cfg, False).blocked
            self._track_blocked(now, blocked and v > 0.05)
            keep = self.config.explore.uturn_keep_curvature and self._on_uturn(behaviour)
            if keep and v > 0.05 and result.v_mps < v:
                # Slowed on the turn (facing the wall by the lane's end): keep to the arc, or the tighter
                # turn falls short of the floor by the wall.
                w = w * result.v_mps / v + (result.omega_radps - w)
                v = result.v_mps
            else:
                v, w = result.v_mps, result.omega_radps
            v, yielding = self._yield(now, v)
            self.yielding = yielding
            avoiding = avoiding or yielding
            if now < self._backoff_until_ns:
                # After a stall: ease away from a mapped wall we touched; otherwise hold still (what hit us
                # may be a person walking through).
                v, w = self._backoff_v, 0.0
            v, w = self.limiter.limit(v, w, now)
            guarded = guard(
                v,
                self._unmapped(np.vstack([front, self.sonar.points(now, rear=True)])),
                self.robot,
                self.config.avoid,
            )
            guarded = map_guard(guarded, self.pose, self._face_distance, self.robot, self.config.avoid)
            if guarded != v:
                avoiding = True
                v = self.limiter.v_mps = guarded  # a hard stop: the limiter's ramp is no use against contact
        mode = reported_mode(behaviour, avoiding)
        command = VelocityCommand(stamp_ns=now, robot_id=self.config.robot_id, v_mps=v, omega_radps=w)
        remaining = None
        if self.pose is not None and path:
            remaining = remaining_m(path, self.pose[:2])
        state = NavigatorState(
            stamp_ns=now,
            robot_id=self.config.robot_id,
            mode=mode,
            goal=self.goal,
            path=tuple((round(x, 3), round(y, 3)) for x, y in path[:200]),
            remaining_m=remaining,
            localized=self.localized,
            explored_frac=self.explored_frac(),
        )
        lookups = self._refine_lookups(now) + self._held_lookups(now)
        events, self._events = self._events, []
        return StepResult(command=command, state=state, events=events, lookups=lookups)

    def _refine_lookups(self, now: int) -> list[tuple[Target, LookupRequest]]:
        """Ask the active goal's pixel again every `refine_period_s` (twice as often while settling)."""
        g = self._goal
        if g is None or g.target.target_id in self._pending:
            return []
        period_ns = self.config.refine_period_s * 1e9 / (2 if g.settle_until_ns is not None else 1)
        if now - g.refine_ns < period_ns:
            return []
        g.refine_ns = now
        self._pending[g.target.target_id] = g.target
        request = LookupRequest(
            stamp_ns=now, cam_id=g.target.cam_id, direction="pixel_to_ground", point=g.target.pixel
        )
        return [(g.target, request)]

    def explored_frac(self) -> float:
        """Fraction of the coverable floor the robot has ever visited."""
        n = int(self.memory.coverable.sum())
        return float((self.ever_visited & self.memory.coverable).sum() / n) if n else 0.0

    # ------------------------------------------------------------------------------------------ approach

    def _approach(self, now: int) -> tuple[float, float, list[tuple[float, float]]]:
        g = self._goal
        assert g is not None and self.pose is not None
        x, y, _ = self.pose
        if math.hypot(g.goal.x_m - x, g.goal.y_m - y) <= self.config.goal_tolerance_m:
            if g.goal.provisional:
                if g.settle_until_ns is None:
                    g.settle_until_ns = now + int(self.config.provisional_settle_s * 1e9)
                    g.refine_ns = 0  # ask again right away: the camera now sees the robot there
                if now < g.settle_until_ns:
                    return 0.0, 0.0, []
            self._goal = None
            text = f"reached ({g.goal.x_m:.2f}, {g.goal.y_m:.2f}) m"
            if g.goal.provisional:
                text += " (provisional: the table still does not cover the pixel)"
            self._events.append(
                NavEvent(
                    EventKind.GOAL_REACHED,
                    text,
                    cam_id=g.goal.cam_id,
                    target_id=g.goal.target_id,
                    track_id=g.track_id,
                    pixel=g.goal.pixel,
                    ground=(g.goal.x_m, g.goal.y_m),
                )
            )
            return 0.0, 0.0, []
        if g.replan or g.path is None:
            g.path = self._plan_to(g.goal)
            g.replan = False
            g.progress_ns = now
            g.best_remaining_m = math.inf
            if g.path is None:
                g.replans += 1
                if g.replans > self.config.max_replans:
                    self._abort(f"no path to ({g.goal.x_m:.2f}, {g.goal.y_m:.2f}) m")
                else:
                    g.replan = True
                return 0.0, 0.0, []
        path = np.asarray(g.path)
        v, w = pursue(self.pose, path, self.limits, self.config.pursuit)
        if map_guard(v, self.pose, self._face_distance, self.robot, self.config.avoid) != v:
            # Cutting the corner round a wall's end the sonar does not see: steer back onto the path (it
            # keeps the inflation from the walls) before going on.
            near = replace(self.config.pursuit, lookahead_m=self.config.avoid.map_guard_lookahead_m)
            v, w = pursue(self.pose, path, self.limits, near)
        remaining = remaining_m(g.path, self.pose[:2])
        if remaining < g.best_remaining_m - self.config.progress_m:
            if math.isfinite(g.best_remaining_m):
                g.replans = max(0, g.replans - 1)  # real progress pays back an earlier blocked replan
            g.best_remaining_m = remaining
            g.progress_ns = now
        elif now - g.progress_ns > self.config.blocked_s * 1e9:
            self._mark_blocked(now)
        return v, w, g.path

    def _plan_to(self, goal: Goal) -> list[tuple[float, float]] | None:
        assert self.pose is not None
        start = (self.pose[0], self.pose[1])
        path = None
        # All clutter first; then only what stayed put (a person's trail is not a wall); then the map alone.
        # (Goals plan without the long static-clutter memory: a person who stood still a while is not a wall.)
        grids = (
            self._grid_with_clutter(static=False),
            self._grid_with_clutter(True, static=False),
            self.grid,
        )
        for grid in grids:
            path = plan(grid, start, (goal.x_m, goal.y_m), self.config.planner)
            if path is not None:
                break
        if path is not None:
            path[0] = start
            self._end_at_goal(path, (goal.x_m, goal.y_m))
        return path

    def _end_at_goal(self, path: list[tuple[float, float]], goal_xy: tuple[float, float]) -> None:
        """The planner ends a path at the free cell centre nearest the goal (on a grid with clutter, up to
        `snap_m` away; within one cell, the path was the start alone): finish it at the goal itself when
        the map allows the last stretch, so the robot gets within the tolerance (avoidance still stops it
        short of whatever stands there)."""
        end = path[-1]
        if len(path) > 1 and math.hypot(end[0] - goal_xy[0], end[1] - goal_xy[1]) < 1e-3:
            return
        if self.grid.segment_traversable(np.asarray(end), np.asarray(goal_xy)):
            path.append(goal_xy)

    def _grid_with_clutter(self, persistent_only: bool = False, static: bool = True) -> OccupancyGrid:
        """The planning grid plus the unmapped sonar hits remembered; `persistent_only` keeps only cells hit
        over at least `clutter_persist_s` (static clutter rather than people walking by). Cells found
        persistent are remembered for `clutter_static_s` (a box on the floor stays where it is) and are in
        both unless `static` is false."""
        horizon = self._now_ns - int(self.config.clutter_memory_s * 1e9)
        self._clutter = [(t, p) for t, p in self._clutter if t >= horizon]
        static_horizon = self._now_ns - int(self.config.clutter_static_s * 1e9)
        self._static_clutter = {k: v for k, v in self._static_clutter.items() if v[0] >= static_horizon}
        points = np.zeros((0, 2))
        if self._clutter:
            points = np.concatenate([p for _, p in self._clutter])
            stamps = np.concatenate([np.full(len(p), t) for t, p in self._clutter])
            cells = self.grid.to_cell(points)
            keys = cells[:, 0] * 100_000 + cells[:, 1]
            order = np.argsort(keys)
            keys, stamps, points = keys[order], stamps[order], points[order]
            uniq, first, counts = np.unique(keys, return_index=True, return_counts=True)
            span = np.maximum.reduceat(stamps, first) - np.minimum.reduceat(stamps, first)
            lasting = span >= self.config.clutter_persist_s * 1e9
            for k, i in zip(uniq[lasting], first[lasting], strict=True):
                self._static_clutter[int(k)] = (self._now_ns, (float(points[i, 0]), float(points[i, 1])))
            if persistent_only:
                points = points[np.repeat(lasting, counts)]
        if static and self._static_clutter:
            points = np.vstack([points, np.asarray([p for _, p in self._static_clutter.values()])])
        if not len(points):
            return self.grid
        return self.grid.with_obstacles(points)

    def _mark_blocked(self, now: int) -> None:
        """No progress, the way shut or a stall: replan the goal with the clutter seen, or choose again."""
        self._blocked_since_ns = None
        if self._goal is not None:
            self._goal.replans += 1
            if self._goal.replans > self.config.max_replans:
                self._abort("blocked: no progress after replanning")
            else:
                self._goal.replan = True
            return
        if self._wander_cell is not None:
            self.explorer.blacklist(self._wander_cell, now)
        self._wander_path = None

    def _track_blocked(self, now: int, blocked: bool) -> None:
        if not blocked:
            self._blocked_since_ns = None
        elif self._blocked_since_ns is None:
            self._blocked_since_ns = now
        elif now - self._blocked_since_ns > self.config.avoid_blocked_s * 1e9:
            self._mark_blocked(now)

    # ------------------------------------------------------------------------------------------ wander

    def _wander(self, now: int) -> tuple[float, float, list[tuple[float, float]]]:
        assert self.pose is not None
        gap = self._gap(now)
        if self.config.wander == "random" or not self.localized:
            grid = self.grid if self.localized else None
            # Not localized while exploring: turn towards open floor (along a corridor, where its ends and
            # doors tell the localizer where it is) rather than by a random angle.
            heads = self.sonar.open_headings(now) if self.config.wander != "random" else None
            v, w = self.random_walk.command(self.pose, gap, grid, heads)
            return v, w, []
        x, y, _ = self.pose
        cell = self._wander_cell
        self.explorer.observe((x, y), self.pose[2])
        need_met = cell is not None and self.explorer.finished(cell)
        reached = bool(self._wander_path) and math.hypot(
            self._wander_path[-1][0] - x, self._wander_path[-1][1] - y
        ) < self.explorer.reached_m(cell)
        stale = now - self._wander_ns > self.config.explore.rechoose_s * 1e9 and not self.explorer.on_lane(
            cell
        )
        if self._wander_path is None or need_met or reached or stale:
            self._choose_wander(now)
        elif self._wander_cell is not None and self._wander_cell != self._uturn_checked:
            self._try_uturn(now)
        if self._wander_path is None:
            v, w = self.random_walk.command(self.pose, gap, self.grid)
            return v, w, []
        path = self._wander_path
        drop_passed(path, (x, y))
        follow, brake = self.explorer.pursuit(self._wander_cell, self.config.pursuit)
        ahead = 0.0
        if self._uturn_start is not None:
            sx, sy = self._uturn_start
            ahead = (sx - x) * math.cos(self.pose[2]) + (sy - y) * math.sin(self.pose[2])
            if ahead < -0.3:
                self._uturn_start = None  # into the new lane
            else:  # a look-ahead that follows the turn's corners
                reach = self._uturn_radius_m + self.config.explore.uturn_lookahead_m
                follow = replace(follow, lookahead_m=min(follow.lookahead_m, reach))
        v, w = pursue(self.pose, np.asarray(path), self.limits, follow, brake_at_end=brake)
        if self._uturn_start is not None:
            v_arc = self.config.explore.uturn_rate_frac * self.limits.omega_radps * self._uturn_radius_m
            v_cap = math.sqrt(v_arc**2 + 2.0 * self.limits.decel_mps2 * max(0.0, ahead))
            if v > v_cap:
                # Slower, on the same curve: capping v alone had turned tighter than the arc.
                w = w * v_cap / v if self.config.explore.uturn_keep_curvature else w
                v = v_cap
        remaining = remaining_m(path, self.pose[:2])
        if v == 0.0 and w != 0.0:
            self._wander_progress_ns = now  # turning in place toward the path is not being blocked
        elif remaining < self._wander_best - self.config.progress_m:
            self._wander_best, self._wander_progress_ns = remaining, now
        elif now - self._wander_progress_ns > self.config.blocked_s * 1e9:
            self._mark_blocked(now)
        return v, w, path

    def _on_uturn(self, behaviour: NavMode) -> bool:
        """Wandering on a U-turn's arc."""
        return behaviour is NavMode.WANDER and self._uturn_start is not None

    def _try_uturn(self, now: int) -> None:
        """Near the end of the lane being swept, look once whether the next lane is a U-turn away."""
        assert self.pose is not None and self._wander_cell is not None
        cfg = self.config.explore
        key = self._wander_cell
        if not cfg.uturn or key[0] != "lane" or not self._wander_path:
            return
        ex, ey = self._wander_path[-1]
        x, y, th = self.pose
        if math.hypot(ex - x, ey - y) > cfg.uturn_peek_m:
            return
        self._uturn_checked = key
        if math.cos(math.atan2(ey - y, ex - x) - th) < 0.9:
            return  # not driving along the lane
        turn = self.explorer.uturn(key, self.pose, now, self._grid_with_clutter())
        if turn is None:
            return
        self._wander_cell, self._wander_path, self._uturn_start, self._uturn_radius_m = turn
        self._uturn_checked = self._wander_cell
        self._wander_ns = now
        self._wander_best, self._wander_progress_ns = math.inf, now

    def _choose_wander(self, now: int) -> None:
        assert self.pose is not None
        self._uturn_start = None
        self._wander_ns = now
        self._wander_best, self._wander_progress_ns = math.inf, now
        choice = self._choose_on_grids(now)
        if choice is None and self.memory.visits.any() and not self.memory.need().any():
            self.explorer.restart()  # everything swept: start another round
            choice = self._choose_on_grids(now)
        if choice is None:
            self._wander_cell, self._wander_path = None, None
            return
        self._wander_cell, self._wander_path = choice

    def _choose_on_grids(self, now: int) -> tuple | None:
        """The explorer's choice on the grid with all sonar clutter; when that leaves no lane (a person's
        trail or a few stray echoes can shut a narrow passage), on the grid with only the clutter that stayed
        put, then on the map alone; the first choice found when none of them leaves a lane."""
        assert self.pose is not None
        first = None
        grids = [self._grid_with_clutter(), self._grid_with_clutter(persistent_only=True), self.grid]
        for k, grid in enumerate(grids):
            if k and grid is grids[k - 1]:
                continue
            choice = self.explorer.choose(self.pose, now, grid)
            if (
                choice is not None
                and choice[0][0] == "lane"
                and (k == 0 or self._leaves_clear(choice[1], grids[0]))
            ):
                return choice
            first = first or choice
        return first

    def _leaves_clear(self, path: list[tuple[float, float]], grid: OccupancyGrid) -> bool:
        """The path's first `leave_check_m` keeps off the clutter on `grid` (no nearer than the robot's radius,
        or than it stands now when nearer): a lane found only on a grid with less clutter must not begin
        by driving into the clutter the robot stands beside (in the office it had stood 160 s by a box,
        each such path aiming past the box's corner)."""
        pts = np.asarray(path, np.float64)
        if len(pts) < 2 or self.config.leave_check_m <= 0:
            return True
        seg = np.hypot(*np.diff(pts, axis=0).T)
        s = np.concatenate([[0.0], np.cumsum(seg)])
        at = np.arange(0.05, min(self.config.leave_check_m, float(s[-1])) + 1e-9, 0.05)
        if not len(at):
            return True
        probe = np.stack([np.interp(at, s, pts[:, 0]), np.interp(at, s, pts[:, 1])], axis=1)
        here = float(grid.clearance_at(pts[:1])[0])
        return bool((grid.clearance_at(probe) >= min(self.robot.radius_m, here - 0.02)).all())

    def _away_from_contact(self) -> float:
        """-0.1 m/s when the nearest mapped wall is ahead of the robot, +0.1 when behind; when none is within
        touching distance the contact was unmapped (clutter, or a person standing: the simulated people
        wait for robots rather than walk into them): back away from the way it was driving."""
        if self.pose is None or not self.localized:
            return 0.0
        x, y, th = self.pose
        r = self.robot.radius_m + 0.1
        if float(self.grid.clearance_at(np.array([[x, y]]))[0]) > r:
            return -0.1 if self.limiter.v_mps >= 0 else 0.1
        h = self.grid.resolution_m
        probe = np.array([[x + h, y], [x - h, y], [x, y + h], [x, y - h]])
        c = self.grid.clearance_at(probe)
        gx, gy = c[0] - c[1], c[2] - c[3]  # clearance grows away from the wall
        return 0.1 if gx * math.cos(th) + gy * math.sin(th) > 0 else -0.1

    def _yield(self, now: int, v: float) -> tuple[float, bool]:
        """Something the map does not explain walking at the robot (see `SonarPicture.approaching`): hold
        still (a body standing still is walked into, it does not collide) until it has not been seen
        approaching for `yield_hold_s`."""
        cfg = self.config.avoid
        ttc, heading = self.sonar.approaching(now, self.limiter.v_mps)
        if ttc < cfg.yield_time_s and math.cos(heading) > -0.3:
            self._yield_until_ns = now + int(cfg.yield_hold_s * 1e9)
        if now < self._yield_until_ns and v > 0:
            return 0.0, True
        return v, False

    def _unmapped(self, points_robot: np.ndarray) -> np.ndarray:
        """The robot-frame points the prior map does not explain (all of them while not localized)."""
        if not self.localized or self.pose is None or not len(points_robot):
            return points_robot
        world = to_world(points_robot, self.pose)
        return points_robot[self.grid.clearance_at(world) > 0.12]

    def _gap(self, now: int) -> float:
        r = avoid(0.0, 0.0, self.sonar.points(now), self.robot, self.config.avoid, turn_when_blocked=False)
        return r.gap_m

    # ------------------------------------------------------------------------------------------ events

    def _same_track(self, target: Target) -> bool:
        g = self._goal
        return (
            g is not None
            and target.track_id is not None
            and g.track_id == target.track_id
            and g.goal.cam_id == target.cam_id
        )

    def _abort(self, why: str) -> None:
        g = self._goal
        if g is None:
            return
        self._goal = None
        self._events.append(
            NavEvent(
                EventKind.GOAL_ABORTED,
                why,
                severity="warning",
                cam_id=g.goal.cam_id,
                target_id=g.goal.target_id,
                track_id=g.track_id,
                pixel=g.goal.pixel,
                ground=(g.goal.x_m, g.goal.y_m),
            )
        )

    def _reject(self, target: Target, why: str, ground: tuple[float, float] | None = None) -> None:
        self._target_event(EventKind.GOAL_REJECTED, target, why, ground=ground)

    def _target_event(
        self,
        kind: EventKind,
        target: Target,
        why: str,
        severity: Literal["info", "warning", "alarm"] = "warning",
        ground: tuple[float, float] | None = None,
    ) -> None:
        self._events.append(
            NavEvent(
                kind,
                why,
                severity=severity,
                cam_id=target.cam_id,
                target_id=target.target_id,
                track_id=target.track_id,
                pixel=target.pixel,
                ground=ground,
            )
        )
