"""Avoid Obstacles: the always-active reactive layer, from the front sonars.

Each fresh front-sonar reading is turned into points in the robot frame (the beam axis and the two cone
edges at the measured range). The free gap ahead is the distance from the front bumper to the nearest point
inside the robot's swept corridor. Forward speed is capped to what can still stop short of it at the robot's
deceleration, allowing for the command latency: v²/(2a) + v·t ≤ gap − stop_gap. Close points beside the
corridor push the heading away from them; when the way ahead is shut, the robot either stops (and the
planner replans) or, in reactive wandering, turns toward the more open side.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from schemas.messages import Sonar
from schemas.robot_model import RobotModel
from services.navigator.sonar_model import explain


@dataclass(frozen=True)
class AvoidConfig:
    """Avoidance tuning, metres and seconds."""

    stop_gap_m: float = 0.15  # free distance ahead of the bumper at which forward motion stops
    corridor_margin_m: float = 0.06  # added to half the body width on each side
    latency_s: float = 0.25  # command-to-motion delay the stopping distance allows for
    influence_m: float = 0.2  # points ahead of the bumper closer than this to the body steer the robot away
    steer_gain_radps: float = 0.8  # turn rate at zero distance from the body
    max_age_s: float = 0.6  # readings older than this are forgotten
    blocked_gap_m: float = 0.3  # below this gap ahead the way counts as shut
    guard_m: float = 0.12  # an unmapped reading this close to the bumper, in the corridor, forbids driving on
    guard_radius_m: float = 0.32  # ... as does one this close to the centre (less than the plan's inflation)
    closing_window_s: float = 0.6  # the gap's rate of change is fitted over this window ...
    closing_range_m: float = 3.5  # ... while the gap is shorter than this
    watch_margin_m: float = 0.35  # the corridor watched for things coming at the robot is this much wider
    mapped_stop_gap_m: float = 0.1  # stop gap for a wall the map explains (the plan already keeps off it)
    mapped_influence_m: float = 0.2  # a wall the map explains steers the robot away only this close ...
    lane_mapped_influence_m: float = 0.05  # ... and on a wander lane (4 cm from the wall) only this close: at
    # 0.2 m the wall beside an outer lane pushed it 3-5 cm off, and the floor strip along the wall out of reach
    mapped_disc: bool = False  # the gap to a wall the map explains is to the body's circle (radius_m)
    explain_tolerance_m: float = 0.1  # a reading this much shorter than the mapped surface is not the map's
    approach_window_s: float = 0.8  # an unmapped reading's range is fitted over this window ...
    approach_min_mps: float = 0.4  # ... and something closing faster than this on its own is approaching
    approach_range_m: float = 2.5  # only things this near count
    approach_max_turn_rad: float = 0.1  # readings taken when the robot faced more than this away from now
    # are left out of the fit: a turning beam sweeps from one surface to another (a wall, the box) and
    # its range jumps as if something approached (session 9: 11 s of false yields a paper run, 9 holds)
    yield_time_s: float = 2.5  # hold still when something approaching would reach the robot within this
    yield_hold_s: float = 1.0  # ... and for this long after it was last seen approaching
    contact_range_m: float = 0.05  # a sonar range at which a thing touches the body
    map_guard_m: float = 0.01  # no translating that brings the body's circle nearer than this to the map's
    # faces (a wall's end or an obstacle's corner beside the robot, where the sonar cones miss it)
    map_guard_lookahead_m: float = 0.15  # approaching a goal and held so: the look-ahead back onto the path


@dataclass(frozen=True)
class AvoidResult:
    """What avoidance made of a desired command."""

    v_mps: float
    omega_radps: float
    gap_m: float  # free distance ahead of the bumper (inf when nothing seen)
    limiting: bool  # avoidance changed the command noticeably
    blocked: bool  # the way ahead is shut


class SonarPicture:
    """The latest reading of each sonar, kept until it is `max_age_s` old; with map wall faces and a pose,
    readings the map explains are placed where the mapped surface is (see sonar_model.py)."""

    def __init__(self, robot: RobotModel, config: AvoidConfig, segments: np.ndarray | None = None) -> None:
        self.robot = robot
        self.config = config
        self.segments = segments
        self._units = {s.index: s for s in robot.sonars}
        self._front = {s.index for s in robot.front_sonars()}
        self._ranges: dict[int, tuple[float, int, tuple[float, float] | None]] = {}
        self._gaps: list[tuple[int, float]] = []
        self._unmapped: dict[int, list[tuple[int, float, float | None]]] = {}  # (stamp, range, heading)
        self.max_range_m = robot.sonar_max_range_m

    def update(self, sonar: Sonar, pose: tuple[float, float, float] | None = None) -> None:
        """Take the new readings of one SIP (`pose`: the robot's map pose then, when localized)."""
        self.max_range_m = sonar.max_range_m
        items = [(i, r) for i, r in sonar.ranges_m.items() if i in self._units]
        spots: list[tuple[float, float] | None] = [None] * len(items)
        if pose is not None and self.segments is not None and items:
            units = [(self._units[i].x_m, self._units[i].y_m, self._units[i].heading_rad) for i, _ in items]
            spots = explain(
                units,
                [r for _, r in items],
                pose,
                self.segments,
                self.robot.sonar_cone_rad,
                sonar.max_range_m,
                self.config.explain_tolerance_m,
            )
        horizon = sonar.stamp_ns - int(self.config.approach_window_s * 1e9)
        heading = None if pose is None else pose[2]
        for (index, range_m), spot in zip(items, spots, strict=True):
            self._ranges[index] = (range_m, sonar.stamp_ns, spot)
            if spot is not None or range_m >= min(0.98 * sonar.max_range_m, self.config.approach_range_m):
                self._unmapped.pop(index, None)
                continue
            hist = [
                h
                for h in self._unmapped.get(index, [])
                if h[0] >= horizon and not self._turned_from(h[2], heading)
            ]
            self._unmapped[index] = [*hist, (sonar.stamp_ns, range_m, heading)]

    def _turned_from(self, then: float | None, now: float | None) -> bool:
        """The robot has turned more than `approach_max_turn_rad` between two headings (False if unknown)."""
        if then is None or now is None:
            return False
        return abs(math.remainder(now - then, math.tau)) > self.config.approach_max_turn_rad

    def approaching(self, stamp_ns: int, v_mps: float) -> tuple[float, float]:
        """(seconds until the soonest thing the map does not explain, closing on the robot faster than
        `approach_min_mps` of its own accord, would touch it; that sonar's heading, robot frame). (inf, 0)
        when nothing approaches. A thing's own speed is its range's fitted rate less the robot's motion along
        the beam."""
        horizon = stamp_ns - int(self.config.approach_window_s * 1e9)
        best, heading = math.inf, 0.0
        for index, hist in self._unmapped.items():
            hist = [h for h in hist if h[0] >= horizon]
            if len(hist) < 2:
                continue
            unit = self._units[index]
            t = np.array([h[0] for h in hist], np.float64) * 1e-9
            r = np.array([h[1] for h in hist])
            if t[-1] - t[0] < 0.1:
                continue
            closing = -float(np.polyfit(t - t[-1], r, 1)[0]) - v_mps * math.cos(unit.heading_rad)
            if closing < self.config.approach_min_mps:
                continue
            ttc = max(0.0, r[-1] - self.config.contact_range_m) / closing
            if ttc < best:
                best, heading = ttc, unit.heading_rad
        return best, heading

    def explained(self, index: int) -> bool:
        """The map explained this sonar's latest reading."""
        entry = self._ranges.get(index)
        return entry is not None and entry[2] is not None

    def fresh(self, stamp_ns: int) -> dict[int, float]:
        """Sonar index -> range of readings no older than `max_age_s` at `stamp_ns`."""
        horizon = int(self.config.max_age_s * 1e9)
        return {i: r for i, (r, t, _) in self._ranges.items() if stamp_ns - t <= horizon}

    def open_headings(self, stamp_ns: int) -> list[tuple[float, float]]:
        """(heading, range) of every fresh sonar reading, robot frame (radians, metres): where it is open."""
        return [(self._units[i].heading_rad, r) for i, r in self.fresh(stamp_ns).items()]

    def points(self, stamp_ns: int, rear: bool = False) -> np.ndarray:
        """(N, 2) obstacle points in the robot frame (x forward, y left), metres, of the front sonars (or the
        rear ring's with `rear`); max-range readings omitted."""
        return self.points_mapped(stamp_ns, rear)[0]

    def points_mapped(self, stamp_ns: int, rear: bool = False) -> tuple[np.ndarray, np.ndarray]:
        """`points`, and (N,) bool: the point is a mapped surface (one point where the map explains the
        reading; the cone's two edges and axis at the measured range otherwise)."""
        half_cone = 0.5 * self.robot.sonar_cone_rad
        horizon = int(self.config.max_age_s * 1e9)
        pts, mapped = [], []
        for i, (r, t, spot) in self._ranges.items():
            if stamp_ns - t > horizon or (i in self._front) == rear:
                continue
            if r >= 0.98 * self.max_range_m or r < self.robot.sonar_min_range_m * 0.5:
                continue
            if spot is not None:
                pts.append(spot)
                mapped.append(True)
                continue
            u = self._units[i]
            for h in (u.heading_rad - half_cone, u.heading_rad, u.heading_rad + half_cone):
                pts.append((u.x_m + r * math.cos(h), u.y_m + r * math.sin(h)))
                mapped.append(False)
        return np.asarray(pts, dtype=np.float64).reshape(-1, 2), np.asarray(mapped, bool)

    def closing_mps(self, gap_m: float, stamp_ns: int, v_mps: float, omega_radps: float) -> float:
        """The closing speed of the obstacle ahead (see `closing_speed`); zero while turning, when the
        corridor sweeps over other things."""
        horizon = stamp_ns - int(self.config.closing_window_s * 1e9)
        if abs(omega_radps) > 0.3 or not math.isfinite(gap_m) or gap_m > self.config.closing_range_m:
            self._gaps = []
            return 0.0
        self._gaps = [(t, g) for t, g in self._gaps if horizon <= t < stamp_ns] + [(stamp_ns, gap_m)]
        return closing_speed(self._gaps, v_mps)


def closing_speed(gaps: list[tuple[int, float]], v_mps: float) -> float:
    """How fast whatever is ahead approaches on its own (≥ 0): the fitted rate at which the gap (stamp ns,
    metres) shrinks, less the robot's own speed."""
    if len(gaps) < 4:
        return 0.0
    t = np.array([x[0] for x in gaps], dtype=np.float64) * 1e-9
    g = np.array([x[1] for x in gaps])
    slope = float(np.polyfit(t - t[-1], g, 1)[0])
    return float(np.clip(-slope - max(v_mps, 0.0), 0.0, 2.0))


def map_guard(
    v_mps: float,
    pose: tuple[float, float, float],
    face_distance: Callable[[np.ndarray], np.ndarray],
    robot: RobotModel,
    config: AvoidConfig,
) -> float:
    """Forbid translating (0) when a step of 5 cm that way would bring the body's circle nearer to the map's
    faces, and within `map_guard_m` of them: the plan keeps off the walls, but turning onto a new path the
    body can swing into a corner the sonar does not see. Turning in place stays allowed."""
    if v_mps == 0.0 or config.map_guard_m < 0:
        return v_mps
    x, y, theta = pose
    step = math.copysign(0.05, v_mps)
    here, ahead = face_distance(
        np.array([[x, y], [x + step * math.cos(theta), y + step * math.sin(theta)]], np.float64)
    )
    if ahead < robot.radius_m + config.map_guard_m and ahead < here:
        return 0.0
    return v_mps


def guard(v_mps: float, points: np.ndarray, robot: RobotModel, config: AvoidConfig) -> float:
    """Forbid translating toward any of `points` (robot frame, all sonars, walls of the map already left
    out) that is inside the swept corridor within `guard_m` of the bumper (front or rear), or closer than
    `guard_radius_m` to the centre on that side: a person walking at the robot is waited for, not pushed."""
    if not len(points):
        return v_mps
    x, y = points[:, 0], points[:, 1]
    in_corridor = np.abs(y) <= 0.5 * robot.width_m + config.corridor_margin_m
    ahead = in_corridor & (x > 0) & (x - robot.length_front_m < config.guard_m)
    behind = in_corridor & (x < 0) & (-robot.length_rear_m - x < config.guard_m)
    # Near the centre, only what lies within 45° of the direction of travel: driving past a thing beside
    # the robot hardly brings it closer.
    near = (np.hypot(x, y) < config.guard_radius_m) & (np.abs(y) < np.abs(x))
    if v_mps > 0 and (ahead | (near & (x > 0))).any():
        return 0.0
    if v_mps < 0 and (behind | (near & (x < 0))).any():
        return 0.0
    return v_mps


def avoid(
    v_mps: float,
    omega_radps: float,
    points_robot: np.ndarray,
    robot: RobotModel,
    config: AvoidConfig,
    turn_when_blocked: bool,
    closing_mps: float = 0.0,
    mapped: np.ndarray | None = None,
) -> AvoidResult:
    """Filter a desired (v, ω) through the obstacle points seen in the robot frame; `mapped` marks points
    that are walls of the map (they may come closer: `mapped_stop_gap_m`)."""
    half_w = 0.5 * robot.width_m + config.corridor_margin_m
    gap = math.inf
    steer = 0.0
    if len(points_robot):
        x, y = points_robot[:, 0], points_robot[:, 1]
        ahead = (x > 0) & (np.abs(y) <= half_w)
        if ahead.any():
            d = x - robot.length_front_m
            if mapped is not None and len(mapped) == len(d):
                if config.mapped_disc:
                    # The map's walls are where the map says: the room left before the body's circle
                    # touches one, driving straight (the corridor's square front corners stopped the robot
                    # turning by a wall it had 4 cm of room to).
                    r = robot.radius_m
                    disc = np.where(np.abs(y) < r, x - np.sqrt(np.maximum(r * r - y * y, 0.0)), np.inf)
                    d = np.where(mapped, disc, d)
                d = np.where(mapped, d + config.stop_gap_m - config.mapped_stop_gap_m, d)
            gap = float(np.min(d[ahead]))
        # Distance of each point from the body's outline (a rectangle), for steering away.
        dx = np.maximum(np.maximum(x - robot.length_front_m, -robot.length_rear_m - x), 0.0)
        dy = np.maximum(np.abs(y) - 0.5 * robot.width_m, 0.0)
        d = np.hypot(dx, dy)
        reach = np.full(len(d), config.influence_m)
        if mapped is not None and len(mapped) == len(d):
            reach = np.where(mapped, config.mapped_influence_m, reach)
        near = (d < reach) & (x > robot.length_front_m)  # not walls alongside
        if near.any():
            push = (1.0 - d[near] / config.influence_m) * -np.sign(y[near] + 1e-9)
            steer = config.steer_gain_radps * float(push[np.argmax(np.abs(push))])
    # Stop within the room left: v²/(2a) + v·t ≤ room; and, for something coming at the robot at closing
    # speed c in the wider watched corridor, v²/(2a) + v·(t + c/a) ≤ its room.
    a = robot.trans_decel_mps2
    v_cap = _stopping_speed(max(0.0, gap - config.stop_gap_m), a, config.latency_s)
    if closing_mps > 0 and len(points_robot):
        moving = points_robot if mapped is None or len(mapped) != len(points_robot) else points_robot[~mapped]
        watch = watch_gap(moving, robot, config)  # what closes in is not a wall of the map
        room = max(0.0, watch - config.stop_gap_m)
        v_cap = min(v_cap, _stopping_speed(room, a, config.latency_s + closing_mps / a))
    blocked = gap < config.blocked_gap_m
    v, w = v_mps, omega_radps
    if v > v_cap:
        v = v_cap
    if v_mps > 0.02:
        w = omega_radps + steer  # only while trying to drive: a turn in place is left alone
    if blocked and turn_when_blocked and v_mps > 0:
        left = points_robot[:, 1] > 0 if len(points_robot) else np.zeros(0, bool)
        left_room = _min_norm(points_robot[left]) if len(points_robot) else math.inf
        right_room = _min_norm(points_robot[~left]) if len(points_robot) else math.inf
        v = 0.0
        w = math.copysign(robot.cruise_rot_vel_radps, 1.0 if left_room >= right_room else -1.0)
    limiting = (v < v_mps - 0.05) or abs(w - omega_radps) > 0.1
    return AvoidResult(v_mps=v, omega_radps=w, gap_m=gap, limiting=limiting, blocked=blocked)


def _stopping_speed(room_m: float, decel_mps2: float, lag_s: float) -> float:
    """The largest v with v²/(2a) + v·lag ≤ room."""
    return -decel_mps2 * lag_s + math.sqrt((decel_mps2 * lag_s) ** 2 + 2 * decel_mps2 * room_m)


def watch_gap(points_robot: np.ndarray, robot: RobotModel, config: AvoidConfig) -> float:
    """Distance ahead of the bumper to the nearest point in the watched (wider) corridor; inf if none."""
    if not len(points_robot):
        return math.inf
    x, y = points_robot[:, 0], points_robot[:, 1]
    inside = (x > 0) & (np.abs(y) <= 0.5 * robot.width_m + config.corridor_margin_m + config.watch_margin_m)
    return float(np.min(x[inside] - robot.length_front_m)) if inside.any() else math.inf


def _min_norm(points: np.ndarray) -> float:
    return float(np.min(np.hypot(points[:, 0], points[:, 1]))) if len(points) else math.inf


def to_world(points_robot: np.ndarray, pose: tuple[float, float, float]) -> np.ndarray:
    """Robot-frame points (N, 2) to the map frame at pose (x m, y m, θ rad)."""
    c, s = math.cos(pose[2]), math.sin(pose[2])
    x, y = points_robot[:, 0], points_robot[:, 1]
    return np.stack([pose[0] + c * x - s * y, pose[1] + s * x + c * y], axis=1)
