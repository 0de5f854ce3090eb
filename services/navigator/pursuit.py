"""Path following by pure pursuit (Coulter 1992), and the velocity/acceleration limits of the robot file.

Pure pursuit steers along the arc through a look-ahead point on the path: curvature κ = 2·sin(α) / L, where α
is the bearing of the point and L its distance. Where the point lies far off the heading, the robot turns in
place first. Forward speed is capped so the robot can still stop at the path's end at its deceleration
(v ≤ √(2·a·d)).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from schemas.robot_model import RobotModel


def wrap_angle(a_rad: float) -> float:
    """An angle wrapped to (-π, π]."""
    return math.atan2(math.sin(a_rad), math.cos(a_rad))


@dataclass(frozen=True)
class PursuitConfig:
    """Pure-pursuit tuning."""

    lookahead_m: float = 0.6
    turn_in_place_rad: float = math.radians(55)  # beyond this heading error, rotate before driving
    heading_gain: float = 2.0  # rad/s per rad of heading error when turning in place


@dataclass(frozen=True)
class Limits:
    """Speed and acceleration limits, SI units."""

    v_mps: float
    omega_radps: float
    accel_mps2: float
    decel_mps2: float
    rot_accel_radps2: float

    @classmethod
    def from_robot(cls, robot: RobotModel) -> Limits:
        """The limits we drive with: the robot file's cruise speeds and accelerations."""
        return cls(
            v_mps=robot.cruise_vel_mps,
            omega_radps=robot.cruise_rot_vel_radps,
            accel_mps2=robot.trans_accel_mps2,
            decel_mps2=robot.trans_decel_mps2,
            rot_accel_radps2=min(robot.rot_accel_radps2, robot.rot_decel_radps2),
        )


def lookahead_point(path: np.ndarray, xy: np.ndarray, lookahead_m: float) -> tuple[np.ndarray, int]:
    """The first point at distance `lookahead_m` along the path beyond the closest point to `xy`, and the
    index of the segment the closest point lies on. Returns the path's end when it is nearer than that."""
    a, b = path[:-1], path[1:]
    ab = b - a
    seg_len2 = np.maximum((ab**2).sum(axis=1), 1e-12)
    t = np.clip(((xy - a) * ab).sum(axis=1) / seg_len2, 0.0, 1.0)
    closest = a + t[:, None] * ab
    gaps = np.hypot(*(closest - xy).T)
    k = int(np.argmin(gaps))
    if gaps[k] > lookahead_m:
        return closest[k], k  # off the path: head back to it first
    # March forward from the closest point until we are lookahead_m away from the robot.
    for i in range(k, len(path) - 1):
        p0 = closest[k] if i == k else path[i]
        p1 = path[i + 1]
        d = p1 - p0
        f = p0 - xy
        aa, bb, cc = float(d @ d), 2.0 * float(f @ d), float(f @ f) - lookahead_m**2
        disc = bb * bb - 4 * aa * cc
        if aa > 1e-12 and disc >= 0:
            s = (-bb + math.sqrt(disc)) / (2 * aa)
            if 0.0 <= s <= 1.0:
                return p0 + s * d, k
    return path[-1], k


def drop_passed(path: list[tuple[float, float]], xy: tuple[float, float], reach_m: float = 0.15) -> None:
    """Drop the vertices of `path` (in place) the robot at `xy` has passed: the first segment's end once
    it is within `reach_m` of it or beyond it along the segment. Pursuit then never turns back to an
    earlier part of a path that folds back on itself (a transit that meets a lane at its far end)."""
    while len(path) > 2:
        (ax, ay), (bx, by) = path[0], path[1]
        ex, ey = bx - ax, by - ay
        beyond = (xy[0] - ax) * ex + (xy[1] - ay) * ey >= ex * ex + ey * ey
        if not (beyond or math.hypot(bx - xy[0], by - xy[1]) < reach_m):
            return
        del path[0]


def pursue(
    pose: tuple[float, float, float],
    path: np.ndarray,
    limits: Limits,
    config: PursuitConfig,
    brake_at_end: bool = True,
) -> tuple[float, float]:
    """(v m/s, ω rad/s) that follow `path` (N × 2 metres) from `pose` (x m, y m, θ rad); without
    `brake_at_end` the robot drives through the path's end (another path will follow)."""
    xy = np.array(pose[:2])
    if len(path) == 1:
        path = np.vstack([xy, path])
    target, _ = lookahead_point(path, xy, config.lookahead_m)
    dx, dy = target - xy
    dist = math.hypot(dx, dy)
    alpha = wrap_angle(math.atan2(dy, dx) - pose[2])
    remaining = dist + float(np.hypot(*np.diff(np.vstack([target, path[-1:]]), axis=0).T).sum())
    if abs(alpha) > config.turn_in_place_rad:
        return 0.0, math.copysign(min(limits.omega_radps, config.heading_gain * abs(alpha)), alpha)
    v = limits.v_mps
    if brake_at_end:
        v = min(v, math.sqrt(2.0 * limits.decel_mps2 * max(remaining, 0.0)))
    # Ease in: full speed only once the heading error is small.
    v *= max(0.0, math.cos(alpha))
    kappa = 2.0 * math.sin(alpha) / max(dist, 1e-3)
    omega = v * kappa
    if abs(omega) > limits.omega_radps:
        v *= limits.omega_radps / abs(omega)
        omega = math.copysign(limits.omega_radps, omega)
    return v, omega


class VelocityLimiter:
    """Caps speeds and their rate of change; time from command stamps."""

    def __init__(self, limits: Limits) -> None:
        self.limits = limits
        self.v_mps = 0.0
        self.omega_radps = 0.0
        self._stamp_ns: int | None = None

    def reset(self, stamp_ns: int) -> None:
        """Forget the last command (e.g. after an e-stop the base has stopped)."""
        self.v_mps, self.omega_radps, self._stamp_ns = 0.0, 0.0, stamp_ns

    def limit(self, v_mps: float, omega_radps: float, stamp_ns: int) -> tuple[float, float]:
        """The command nearest to (v, ω) within speed limits and reachable from the last one."""
        dt = 0.0 if self._stamp_ns is None else max(0.0, (stamp_ns - self._stamp_ns) * 1e-9)
        dt = min(dt, 0.5)  # after a gap, do not jump more than half a second's change
        self._stamp_ns = stamp_ns
        lim = self.limits
        v = float(np.clip(v_mps, -lim.v_mps, lim.v_mps))
        w = float(np.clip(omega_radps, -lim.omega_radps, lim.omega_radps))
        speeding_up = abs(v) > abs(self.v_mps) and v * self.v_mps >= 0
        dv = (lim.accel_mps2 if speeding_up else lim.decel_mps2) * dt
        self.v_mps = float(np.clip(v, self.v_mps - dv, self.v_mps + dv))
        dw = lim.rot_accel_radps2 * dt
        self.omega_radps = float(np.clip(w, self.omega_radps - dw, self.omega_radps + dw))
        return self.v_mps, self.omega_radps
