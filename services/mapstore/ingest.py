"""Ingest: pair each camera's robot sighting with the localizer's pose at the same stamp, and gate it.

With the robot's odometry (the localizer updates only every few hundred ms): the nearest pose within
`max_pose_age_ns` of the sighting is carried to the sighting's stamp by the odometry increment between the
two stamps, pose ⊕ (odom(t_pose)⁻¹ ⊕ odom(t_sighting)), odometry interpolated between the readings around
each stamp (at most `max_odom_gap_ns` apart; else the nearest reading within `max_skew_ns`). Without odometry: linear interpolation between the poses just before and after
when both are within `max_skew_ns`, else the nearest pose within `max_skew_ns`. A sighting waits (bounded)
until odometry (or a pose) at or after its stamp has arrived, so late messages still pair.

Gates (each rejection is counted by reason, nothing rejected is stored): the sighting is marked `confident`;
contact pixel and pose are finite; the pixel lies inside the image; the pose (both poses, when interpolating)
is `converged`; a pose lies within the skew; the robot is one this store serves.
"""

from __future__ import annotations

import bisect
import math
from collections import Counter, deque
from dataclasses import dataclass, field

from schemas.messages import Detections, Odometry, PoseEstimate


@dataclass(frozen=True)
class IngestConfig:
    """Pairing and gating settings."""

    max_skew_ns: int = 60_000_000
    max_pose_age_ns: int = 1_500_000_000  # with odometry: how far a pose may be carried
    odom_buffer: int = 200  # odometry readings kept per robot (20 s at 10 Hz)
    max_odom_gap_ns: int = 250_000_000  # odometry is interpolated between readings at most this far apart
    pose_buffer: int = 512  # poses kept per robot (a sighting stream lagging the pose stream still pairs)
    pending_max: int = 2048  # detections waiting for later odometry or a pose, over all cameras (a bound)
    robot_radius_m: dict[str, float] = field(default_factory=dict)  # robot id -> footprint radius
    default_radius_m: float = 0.25
    robots: tuple[str, ...] = ()  # robots served; empty = any robot that publishes a pose


@dataclass(frozen=True, slots=True)
class Candidate:
    """A paired, gated (pixel, robot centre) observation, not yet stored."""

    cam_id: str
    robot_id: str
    u: float
    v: float
    robot_x: float
    robot_y: float
    robot_theta: float
    radius_m: float
    stamp_ns: int
    pose_stamp_ns: int
    pose_confidence: float
    blob_confidence: float
    width: int
    height: int


def _stamp(p: PoseEstimate) -> int:
    return p.stamp_ns


class Pairer:
    """Pairs Detections with PoseEstimates by stamp. Pure: time comes only from the messages."""

    def __init__(self, cfg: IngestConfig) -> None:
        self.cfg = cfg
        self.poses: dict[str, deque[PoseEstimate]] = {}
        self.odoms: dict[str, deque[Odometry]] = {}
        self.pending: deque[tuple[Detections, str]] = deque()
        self.rejected: Counter[str] = Counter()
        self.no_sighting = 0

    def _reject(self, reason: str) -> None:
        self.rejected[reason] += 1

    def on_pose(self, pose: PoseEstimate) -> list[Candidate]:
        """Take a pose; returns the candidates of waiting detections it resolves."""
        if not all(math.isfinite(a) for a in (pose.x_m, pose.y_m, pose.theta_rad)):
            self._reject("non_finite_pose")
            return []
        if self.cfg.robots and pose.robot_id not in self.cfg.robots:
            self._reject("unknown_robot")
            return []
        buf = self.poses.setdefault(pose.robot_id, deque(maxlen=self.cfg.pose_buffer))
        if not buf or pose.stamp_ns >= buf[-1].stamp_ns:
            buf.append(pose)
        else:  # out of order: keep the buffer sorted
            items = list(buf)
            bisect.insort(items, pose, key=lambda p: p.stamp_ns)
            buf.clear()
            buf.extend(items[-self.cfg.pose_buffer :])
        if pose.robot_id in self.odoms:
            return []  # sightings of this robot wait for odometry instead
        return self._resolve_waiting(pose.robot_id, pose.stamp_ns)

    def on_odometry(self, odom: Odometry) -> list[Candidate]:
        """Take an odometry reading; returns the candidates of waiting detections it resolves."""
        if not all(math.isfinite(a) for a in (odom.x_m, odom.y_m, odom.theta_rad)):
            self._reject("non_finite_odometry")
            return []
        if self.cfg.robots and odom.robot_id not in self.cfg.robots:
            return []
        buf = self.odoms.setdefault(odom.robot_id, deque(maxlen=self.cfg.odom_buffer))
        if buf and odom.stamp_ns <= buf[-1].stamp_ns:
            return []  # odometry is monotonic per robot; a repeat or reordering adds nothing
        buf.append(odom)
        return self._resolve_waiting(odom.robot_id, odom.stamp_ns)

    def _resolve_waiting(self, robot_id: str, stamp_ns: int) -> list[Candidate]:
        out: list[Candidate] = []
        keep: deque[tuple[Detections, str]] = deque()
        for det, robot in self.pending:
            if robot == robot_id and det.stamp_ns <= stamp_ns:
                c = self._resolve(det, robot)
                if c is not None:
                    out.append(c)
            else:
                keep.append((det, robot))
        self.pending = keep
        return out

    def on_detections(self, det: Detections) -> list[Candidate]:
        """Take one frame's detections: a candidate per robot sighting that can be paired now (others wait
        for later odometry or a pose, or are rejected)."""
        sightings = det.robots or ((det.robot,) if det.robot is not None else ())
        if not sightings:
            self.no_sighting += 1
            return []
        if len(sightings) == 1 and sightings[0] == det.robot:
            return self._on_sighting(det)
        out: list[Candidate] = []
        for s in sightings:  # one single-sighting view of the frame per robot
            out.extend(self._on_sighting(det.model_copy(update={"robot": s, "robots": (s,)})))
        return out

    def _on_sighting(self, det: Detections) -> list[Candidate]:
        s = det.robot
        assert s is not None
        if not s.confident:
            self._reject("blob_not_confident")
            return []
        u, v = s.contact
        if not (math.isfinite(u) and math.isfinite(v)):
            self._reject("non_finite_pixel")
            return []
        if not (0 <= u <= det.width - 1 and 0 <= v <= det.height - 1):
            self._reject("pixel_outside_image")
            return []
        robot = s.robot_id
        if robot is None:
            known = self.cfg.robots or tuple(self.poses)
            if len(known) != 1:
                self._reject("robot_ambiguous")
                return []
            robot = known[0]
        if self.cfg.robots and robot not in self.cfg.robots:
            self._reject("unknown_robot")
            return []
        buf = self.odoms.get(robot) or self.poses.get(robot)
        if buf and buf[-1].stamp_ns >= det.stamp_ns:
            c = self._resolve(det, robot)
            return [] if c is None else [c]
        self.pending.append((det, robot))
        out: list[Candidate] = []
        while len(self.pending) > self.cfg.pending_max:
            old, r = self.pending.popleft()
            c = self._resolve(old, r)
            if c is not None:
                out.append(c)
        return out

    def flush(self) -> list[Candidate]:
        """Resolve every waiting detection with the poses at hand (e.g. at shutdown or when poses stop)."""
        out = [c for det, r in self.pending if (c := self._resolve(det, r)) is not None]
        self.pending.clear()
        return out

    def flush_older_than(self, stamp_ns: int) -> list[Candidate]:
        """Resolve waiting detections stamped before `stamp_ns` (their later pose is not coming)."""
        out: list[Candidate] = []
        keep: deque[tuple[Detections, str]] = deque()
        for det, r in self.pending:
            if det.stamp_ns < stamp_ns:
                c = self._resolve(det, r)
                if c is not None:
                    out.append(c)
            else:
                keep.append((det, r))
        self.pending = keep
        return out

    def _resolve(self, det: Detections, robot: str) -> Candidate | None:
        if robot in self.odoms:
            return self._resolve_with_odometry(det, robot)
        buf = self.poses.get(robot)
        if not buf:
            self._reject("no_pose_within_skew")
            return None
        i = bisect.bisect_left(buf, det.stamp_ns, key=_stamp)
        before = buf[i - 1] if i > 0 else None
        after = buf[i] if i < len(buf) else None
        skew = self.cfg.max_skew_ns
        ok_b = before is not None and det.stamp_ns - before.stamp_ns <= skew
        ok_a = after is not None and after.stamp_ns - det.stamp_ns <= skew
        if ok_a and after.stamp_ns == det.stamp_ns:
            poses = (after,)
        elif ok_a and ok_b:
            poses = (before, after)
        elif ok_a or ok_b:
            poses = (after,) if ok_a else (before,)
        else:
            self._reject("no_pose_within_skew")
            return None
        if not all(p.converged for p in poses):
            self._reject("pose_not_converged")
            return None
        if len(poses) == 2:
            a, b = poses
            w = (det.stamp_ns - a.stamp_ns) / (b.stamp_ns - a.stamp_ns)
            x = a.x_m + w * (b.x_m - a.x_m)
            y = a.y_m + w * (b.y_m - a.y_m)
            th = a.theta_rad + w * math.remainder(b.theta_rad - a.theta_rad, math.tau)
            conf = min(a.confidence, b.confidence)
            pose_stamp = a.stamp_ns if w < 0.5 else b.stamp_ns
        else:
            p = poses[0]
            x, y, th, conf, pose_stamp = p.x_m, p.y_m, p.theta_rad, p.confidence, p.stamp_ns
        return self._candidate(det, robot, x, y, th, conf, pose_stamp)

    def _odom_at(self, robot: str, stamp_ns: int) -> tuple[float, float, float] | None:
        """Odometry pose (x, y, theta) at a stamp: interpolated between readings within the skew."""
        buf = self.odoms[robot]
        i = bisect.bisect_left(buf, stamp_ns, key=_stamp)
        skew = self.cfg.max_skew_ns
        a = buf[i - 1] if i > 0 else None
        b = buf[i] if i < len(buf) else None
        if a is not None and b is not None and 0 < b.stamp_ns - a.stamp_ns <= self.cfg.max_odom_gap_ns:
            w = (stamp_ns - a.stamp_ns) / (b.stamp_ns - a.stamp_ns)
            dth = math.remainder(b.theta_rad - a.theta_rad, math.tau)
            return a.x_m + w * (b.x_m - a.x_m), a.y_m + w * (b.y_m - a.y_m), a.theta_rad + w * dth
        ok_a = a is not None and stamp_ns - a.stamp_ns <= skew
        ok_b = b is not None and b.stamp_ns - stamp_ns <= skew
        near = b if ok_b else a if ok_a else None
        return None if near is None else (near.x_m, near.y_m, near.theta_rad)

    def _resolve_with_odometry(self, det: Detections, robot: str) -> Candidate | None:
        poses = self.poses.get(robot)
        if not poses:
            self._reject("no_pose_within_skew")
            return None
        pose = min(poses, key=lambda p: abs(p.stamp_ns - det.stamp_ns))
        if abs(pose.stamp_ns - det.stamp_ns) > self.cfg.max_pose_age_ns:
            self._reject("no_pose_within_skew")
            return None
        if not pose.converged:
            self._reject("pose_not_converged")
            return None
        at_det = self._odom_at(robot, det.stamp_ns)
        at_pose = self._odom_at(robot, pose.stamp_ns)
        if at_det is None or at_pose is None:
            self._reject("no_odometry_within_skew")
            return None
        # Increment in the odometry frame, expressed in the robot frame at t_pose, applied to the pose.
        dx, dy = at_det[0] - at_pose[0], at_det[1] - at_pose[1]
        c, s_ = math.cos(at_pose[2]), math.sin(at_pose[2])
        fx, fy = c * dx + s_ * dy, -s_ * dx + c * dy
        c, s_ = math.cos(pose.theta_rad), math.sin(pose.theta_rad)
        x = pose.x_m + c * fx - s_ * fy
        y = pose.y_m + s_ * fx + c * fy
        th = pose.theta_rad + math.remainder(at_det[2] - at_pose[2], math.tau)
        return self._candidate(det, robot, x, y, th, pose.confidence, pose.stamp_ns)

    def _candidate(
        self, det: Detections, robot: str, x: float, y: float, th: float, conf: float, pose_stamp: int
    ) -> Candidate:
        s = det.robot
        assert s is not None
        return Candidate(
            cam_id=det.cam_id,
            robot_id=robot,
            u=float(s.contact[0]),
            v=float(s.contact[1]),
            robot_x=float(x),
            robot_y=float(y),
            robot_theta=float(math.remainder(th, math.tau)),
            radius_m=self.cfg.robot_radius_m.get(robot, self.cfg.default_radius_m),
            stamp_ns=det.stamp_ns,
            pose_stamp_ns=pose_stamp,
            pose_confidence=float(conf),
            blob_confidence=float(s.confidence),
            width=det.width,
            height=det.height,
        )
