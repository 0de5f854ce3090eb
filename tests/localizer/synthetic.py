"""A synthetic robot for the localizer's unit tests: exact ray-cast sonar with noise on a small map.

Not the simulator: it shares the localizer's own ray caster, so it tests the filter's mechanics
(convergence, tracking, recovery), not its fit to real sonar physics.
"""

from __future__ import annotations

import math

import numpy as np

from schemas.messages import Odometry, Sonar
from schemas.prior_map import PriorMap
from schemas.robot_model import RobotModel
from services.localizer.freespace import distance_to_segments
from services.localizer.raycast import cast_rays
from sim.geometry import ray_cast

ROOM = PriorMap(
    name="room",
    outline=((0, 0), (8, 0), (8, 6), (0, 6)),
    walls=(((3, 0), (3, 2.5)), ((5.5, 6), (5.5, 4), (7, 4))),
    # Deliberately without symmetries (a rotated copy of the room must not fit the readings).
    obstacles=(
        ((1, 3.8), (2.4, 3.8), (1, 5)),
        ((5, 1.2), (6.5, 1.2), (6.5, 2), (5, 2)),
        ((7.4, 5.4), (8, 5.4), (8, 6)),
    ),
)


class SyntheticRobot:
    """Drives in a map (ROOM unless given); reports odometry (with drift) and all 8 front sonars every step."""

    def __init__(
        self,
        robot: RobotModel,
        seed: int,
        start: tuple[float, float, float] = (1.5, 1.5, 0.0),
        prior_map: PriorMap = ROOM,
    ):
        self.robot = robot
        self.rng = np.random.default_rng(seed)
        self.true = np.array(start, dtype=np.float64)
        self.odom = np.zeros(3)
        self.stamp_ns = 1_000_000_000
        self.segments = prior_map.segments()
        self.others: list[tuple[float, float, float]] = []  # round bodies (x, y, radius m) the sonar sees

    def step(self, v_mps: float, omega_radps: float, dt_s: float = 0.1) -> tuple[Odometry, Sonar]:
        """Move (not into walls), then report odometry (3 % scale error on turning) and noisy sonar ranges."""
        ahead = self.true[:2] + v_mps * dt_s * np.array([math.cos(self.true[2]), math.sin(self.true[2])])
        if distance_to_segments(ahead[None], self.segments)[0] < self.robot.radius_m:
            v_mps = 0.0
        for pose, scale in ((self.true, 1.0), (self.odom, 1.03)):
            pose[2] += omega_radps * dt_s * scale
            pose[0] += v_mps * dt_s * math.cos(pose[2])
            pose[1] += v_mps * dt_s * math.sin(pose[2])
        self.stamp_ns += int(dt_s * 1e9)
        odom = Odometry(
            stamp_ns=self.stamp_ns,
            robot_id="r1",
            x_m=float(self.odom[0]),
            y_m=float(self.odom[1]),
            theta_rad=float(self.odom[2]),
            v_mps=v_mps,
            omega_radps=omega_radps,
        )
        return odom, self.sonar()

    def sonar(self) -> Sonar:
        """All 8 front sonars from the true pose (walls and `others`), σ = 2 cm noise."""
        x, y, th = self.true
        units = self.robot.front_sonars()
        mx, my = np.array([u.x_m for u in units]), np.array([u.y_m for u in units])
        sx = x + math.cos(th) * mx - math.sin(th) * my
        sy = y + math.sin(th) * mx + math.cos(th) * my
        heading = th + np.array([u.heading_rad for u in units])
        r = cast_rays(self.segments, sx, sy, heading, self.robot.sonar_max_range_m)
        if self.others:
            dirs = np.column_stack([np.cos(heading), np.sin(heading)])
            r = np.minimum(
                r, ray_cast(np.column_stack([sx, sy]), dirs, np.empty((0, 4)), np.array(self.others))[0]
            )
        r = np.clip(r + self.rng.normal(0, 0.02, len(units)), 0.0, self.robot.sonar_max_range_m)
        ranges = {u.index: float(v) for u, v in zip(units, r, strict=True)}
        return Sonar(
            stamp_ns=self.stamp_ns, robot_id="r1", ranges_m=ranges, max_range_m=self.robot.sonar_max_range_m
        )

    def wander_command(self, sonar: Sonar) -> tuple[float, float]:
        """Reactive wander: forward, turning away from the nearer side when something is close ahead."""
        r = sonar.ranges_m
        front = min(r[3], r[4])
        left, right = min(r[1], r[2]), min(r[5], r[6])
        if front < 0.7:
            return 0.0, 0.8
        return 0.4, 0.6 * (left - right) / max(left + right, 1e-6)
