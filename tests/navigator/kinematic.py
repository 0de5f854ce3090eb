"""A tiny kinematic world for the navigator core's unit tests: a unicycle integrated at 50 Hz with the
robot file's acceleration limits, a circular body that stops (and stalls) at walls, and front sonars
ray-cast against the segments (beam axis and cone edges, nearest hit)."""

from __future__ import annotations

import math

import numpy as np

from schemas.messages import Odometry, PoseEstimate, Sonar
from schemas.prior_map import PriorMap
from schemas.robot_model import RobotModel

ROOMS = PriorMap(
    name="rooms",
    # 8 x 5 m: a wall at x = 4 with a 1 m door at y in [2, 3], and a box in the left room.
    outline=((0.0, 0.0), (8.0, 0.0), (8.0, 5.0), (0.0, 5.0)),
    walls=(((4.0, 0.0), (4.0, 2.0)), ((4.0, 3.0), (4.0, 5.0))),
    obstacles=(((1.5, 1.5), (2.5, 1.5), (2.5, 3.5), (1.5, 3.5)),),
)


def ray_distances(
    origins: np.ndarray, headings: np.ndarray, segments: np.ndarray, max_m: float
) -> np.ndarray:
    """Distance along each ray (origin (N, 2), heading (N,)) to the first segment it meets, capped at max_m."""
    d = np.stack([np.cos(headings), np.sin(headings)], axis=1)[:, None, :]
    o = origins[:, None, :]
    p, q = segments[None, :, :2], segments[None, :, 2:]
    e = q - p
    denom = d[..., 0] * e[..., 1] - d[..., 1] * e[..., 0]
    w = p - o
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (w[..., 0] * e[..., 1] - w[..., 1] * e[..., 0]) / denom
        s = (w[..., 0] * d[..., 1] - w[..., 1] * d[..., 0]) / denom
    hit = (np.abs(denom) > 1e-12) & (t > 0) & (s >= 0) & (s <= 1)
    t = np.where(hit, t, np.inf)
    return np.minimum(t.min(axis=1), max_m)


def clearance(xy: tuple[float, float], segments: np.ndarray) -> float:
    """Distance from a point to the nearest segment."""
    p = np.asarray(xy)
    a, b = segments[:, :2], segments[:, 2:]
    ab = b - a
    t = np.clip(((p - a) * ab).sum(axis=1) / np.maximum((ab**2).sum(axis=1), 1e-12), 0.0, 1.0)
    return float(np.min(np.hypot(*(a + t[:, None] * ab - p).T)))


class KinematicRobot:
    """A unicycle on a floor plan (plus optional extra segments the plan does not show)."""

    def __init__(
        self,
        robot: RobotModel,
        prior_map: PriorMap,
        pose: tuple[float, float, float],
        extra_segments: np.ndarray | None = None,
        robot_id: str = "r1",
    ) -> None:
        self.robot = robot
        self.robot_id = robot_id
        segs = prior_map.segments()
        self.segments = segs if extra_segments is None else np.vstack([segs, extra_segments])
        self.x, self.y, self.theta = pose
        self.v = self.omega = 0.0
        self.cmd = (0.0, 0.0)
        self.t_ns = 0
        self.stalled = False
        self.stalls = 0
        self.distance_m = 0.0

    def set_command(self, v_mps: float, omega_radps: float) -> None:
        """The base's velocity set-point."""
        self.cmd = (v_mps, omega_radps)

    def advance(self, dt_s: float, substeps: int = 5) -> None:
        """Integrate dt_s with acceleration limits; the body stops short of any wall."""
        h = dt_s / substeps
        r = self.robot
        stalled_now = False
        for _ in range(substeps):
            self.v += float(np.clip(self.cmd[0] - self.v, -r.trans_decel_mps2 * h, r.trans_accel_mps2 * h))
            self.omega += float(
                np.clip(self.cmd[1] - self.omega, -r.rot_accel_radps2 * h, r.rot_accel_radps2 * h)
            )
            th = self.theta + self.omega * h
            nx = self.x + self.v * h * math.cos(th)
            ny = self.y + self.v * h * math.sin(th)
            before = clearance((self.x, self.y), self.segments)
            after = clearance((nx, ny), self.segments)
            if after < r.radius_m and after < before:
                stalled_now = stalled_now or abs(self.v) > 1e-3
                self.v = 0.0
                self.theta = th
            else:
                self.distance_m += math.hypot(nx - self.x, ny - self.y)
                self.x, self.y, self.theta = nx, ny, th
        if stalled_now and not self.stalled:
            self.stalls += 1
        self.stalled = stalled_now
        self.t_ns += int(round(dt_s * 1e9))

    def pose_msg(self, converged: bool = True) -> PoseEstimate:
        """The true pose as a localizer estimate."""
        return PoseEstimate(
            stamp_ns=self.t_ns,
            robot_id=self.robot_id,
            map_id="test",
            x_m=self.x,
            y_m=self.y,
            theta_rad=self.theta,
            covariance=(0.01, 0, 0, 0, 0.01, 0, 0, 0, 0.01),
            converged=converged,
            confidence=0.9 if converged else 0.1,
            n_particles=100,
        )

    def sonar_msg(self) -> Sonar:
        """All 8 front sonars, nearest hit within the cone."""
        units = self.robot.front_sonars()
        c, s = math.cos(self.theta), math.sin(self.theta)
        origins, heads = [], []
        for u in units:
            ox, oy = self.x + c * u.x_m - s * u.y_m, self.y + s * u.x_m + c * u.y_m
            for dh in (-0.5 * self.robot.sonar_cone_rad, 0.0, 0.5 * self.robot.sonar_cone_rad):
                origins.append((ox, oy))
                heads.append(self.theta + u.heading_rad + dh)
        d = ray_distances(np.asarray(origins), np.asarray(heads), self.segments, self.robot.sonar_max_range_m)
        d = d.reshape(len(units), 3).min(axis=1)
        return Sonar(
            stamp_ns=self.t_ns,
            robot_id=self.robot_id,
            ranges_m={u.index: float(r) for u, r in zip(units, d, strict=True)},
            max_range_m=self.robot.sonar_max_range_m,
        )

    def odom_msg(self) -> Odometry:
        """Odometry (true motion) with the stall flags."""
        return Odometry(
            stamp_ns=self.t_ns,
            robot_id=self.robot_id,
            x_m=self.x,
            y_m=self.y,
            theta_rad=self.theta,
            v_mps=self.v,
            omega_radps=self.omega,
            left_stall=self.stalled,
            right_stall=self.stalled,
            motors_enabled=True,
        )


def box(x0: float, y0: float, x1: float, y1: float) -> np.ndarray:
    """The four edges of an axis-aligned box as segments."""
    return np.array(
        [[x0, y0, x1, y0], [x1, y0, x1, y1], [x1, y1, x0, y1], [x0, y1, x0, y0]], dtype=np.float64
    )


def run(
    core, body: KinematicRobot, seconds: float, dt_s: float = 0.1, converged: bool = True, until=None
) -> list:
    """Feed the core from the body at dt_s for `seconds` (or until `until(result)`); returns all results."""
    results = []
    for _ in range(int(round(seconds / dt_s))):
        core.on_pose(body.pose_msg(converged))
        core.on_sonar(body.sonar_msg())
        core.on_odom(body.odom_msg())
        res = core.step(body.t_ns)
        body.set_command(res.command.v_mps, res.command.omega_radps)
        results.append(res)
        if until is not None and until(res):
            break
        body.advance(dt_s)
    return results
