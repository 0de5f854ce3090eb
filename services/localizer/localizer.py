"""One robot's localizer: bus messages in, pose estimates out, around the particle filter.

It keeps what the filter itself does not: the odometry history (so each sonar reading is placed where the
robot was when it was taken), which front beams are fresh, update gating, the converged flag and confidence,
and link-loss / odometry-jump handling. Time comes only from message stamps.

Confidence = (probability mass within R of the estimate) × (EMA of the share of beams that agree with the
map as seen from the estimate). `converged` turns on at `converge_confidence` with a tight enough cloud and
off below `lose_confidence` (hysteresis). The mapping store stores correspondences only while it is set.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from schemas.messages import EventKind, Odometry, ParticleCloud, PoseEstimate, Sonar
from schemas.prior_map import PriorMap
from schemas.robot_model import RobotModel
from services.localizer.ambiguity import Ambiguity, Verdict
from services.localizer.bodies import BodyCaster
from services.localizer.freespace import FreeSpace
from services.localizer.particle_filter import Estimate, FilterConfig, ParticleFilter, wrap
from services.localizer.raycast import Caster, ExactCaster, TableCaster

Pose2 = tuple[float, float, float]


def make_caster(
    prior_map: PriorMap, robot: RobotModel, config: FilterConfig, cache_dir: str | Path | None
) -> Caster:
    """The ray caster the configuration names (the table is loaded from / written to cache_dir)."""
    segments = prior_map.segments()
    max_range_m = robot.sonar_max_range_m
    cone_rad = robot.sonar_cone_rad if config.sonar_cone else 0.0
    if config.caster == "exact":
        return ExactCaster(segments, max_range_m, cone_rad, config.cone_rays, config.max_incidence_rad)
    return TableCaster(
        segments,
        prior_map.bounds(),
        max_range_m,
        res_m=config.table_res_m,
        n_theta=config.table_n_theta,
        cone_rad=cone_rad,
        cache_dir=cache_dir,
        max_incidence_rad=config.max_incidence_rad,
    )


def relative(a: Pose2, b: Pose2) -> Pose2:
    """Pose b expressed in the frame of pose a (a⁻¹ ∘ b)."""
    c, s = math.cos(a[2]), math.sin(a[2])
    dx, dy = b[0] - a[0], b[1] - a[1]
    return (c * dx + s * dy, -s * dx + c * dy, float(wrap(b[2] - a[2])))


def compose(a: Pose2, b: Pose2) -> Pose2:
    """a ∘ b."""
    c, s = math.cos(a[2]), math.sin(a[2])
    return (a[0] + c * b[0] - s * b[1], a[1] + s * b[0] + c * b[1], float(wrap(a[2] + b[2])))


@dataclass
class Notice:
    """Something the adapter should tell the world (an event) or count (a dropped input)."""

    kind: EventKind | None
    text: str
    severity: str = "info"
    drop_reason: str | None = None


@dataclass
class UpdateStats:
    """Counters the evaluation and health reports read."""

    sonar_messages: int = 0
    updates: int = 0
    gated: int = 0
    link_losses: int = 0
    odometry_jumps: int = 0
    relocalizations: int = 0
    ambiguous_holds: int = 0  # updates the flag stayed down only because a rival pose fit as well
    rival_takeovers: int = 0  # times half the belief moved to a rival that explained the history better
    dropped: dict[str, int] = field(default_factory=dict)


class Localizer:
    """A robot's Monte Carlo localizer on a prior map."""

    def __init__(
        self,
        prior_map: PriorMap,
        robot: RobotModel,
        config: FilterConfig,
        robot_id: str = "r1",
        seed: int = 0,
        cache_dir: str | Path | None = None,
        caster: Caster | None = None,
    ):
        self.prior_map = prior_map
        self.robot = robot
        self.config = config
        self.robot_id = robot_id
        self.max_range_m = robot.sonar_max_range_m
        self.caster = caster or make_caster(prior_map, robot, config, cache_dir)
        res = config.table_res_m if config.caster == "table" else 0.05
        self.free_space = FreeSpace(prior_map, res_m=res, clearance_m=config.free_clearance_m)
        self.body_caster = (
            BodyCaster(
                self.max_range_m,
                robot.sonar_cone_rad if config.sonar_cone else 0.0,
                config.cone_rays,
                config.max_incidence_rad,
            )
            if config.other_robots
            else None
        )
        self.filter = ParticleFilter(
            config, self.free_space, self.caster, np.random.default_rng(seed), self.body_caster
        )
        self.ambiguity = (
            Ambiguity(config, prior_map.segments(), self.caster) if config.ambiguity_test else None
        )
        self.verdict: Verdict | None = None
        self.updates_since_takeover = 0
        self.updates_since_check = 0
        self.rival_checks = 0  # tests in a row a rival led the tracked estimate by the margin
        sonars = robot.front_sonars() if config.sonar_set == "front" else robot.sonars
        self.mounts = {s.index: (s.x_m, s.y_m, s.heading_rad) for s in sonars}
        self.min_beams = config.min_beams_per_update
        self.last_heard_ns: dict[int, int] = {}  # sonar index -> stamp of its latest reading
        self.odom_history: deque[tuple[int, Pose2]] = deque(maxlen=64)
        self.filter_odom: Pose2 | None = None  # odometry pose the particles were last drifted to
        self.pending: dict[int, tuple[float, Pose2]] = {}  # sonar index -> (range m, odom pose at reading)
        self.fit_ema = 0.0
        self.converged = False
        self.confidence = 0.0
        self.lost_updates = 0
        self.held_updates = 0
        self.last_estimate: Estimate | None = None
        self.other_robots: dict[str, PoseEstimate] = {}  # robot id -> its latest converged pose
        self.stats = UpdateStats()

    # ------------------------------------------------------------------------------------------ inputs
    def on_odometry(self, msg: Odometry) -> list[Notice]:
        """Record an odometry pose; detect link loss (a gap in stamps) and odometry jumps or resets."""
        pose = (msg.x_m, msg.y_m, msg.theta_rad)
        if not self.odom_history:
            self.odom_history.append((msg.stamp_ns, pose))
            self.filter_odom = pose
            return []
        last_ns, last_pose = self.odom_history[-1]
        if msg.stamp_ns <= last_ns:
            return [self._drop("odometry stamp not newer than the last")]
        dt_s = (msg.stamp_ns - last_ns) * 1e-9
        step = relative(last_pose, pose)
        c = self.config
        jumped = (
            math.hypot(step[0], step[1]) > c.max_speed_mps * dt_s + 0.05
            or abs(step[2]) > c.max_turn_radps * dt_s + 0.05
        )
        notices: list[Notice] = []
        if dt_s > c.link_loss_s or jumped:
            # The robot may have moved unseen (or its odometry was reset): restart odometry from here and
            # widen the belief instead of applying a delta nobody can vouch for.
            self._drift_to(last_pose)
            self.odom_history.clear()
            self.pending.clear()
            self.filter_odom = pose
            if dt_s > c.link_loss_s:
                self.stats.link_losses += 1
                text = f"odometry gap of {dt_s:.1f} s (link loss); relocalizing"
            else:
                self.stats.odometry_jumps += 1
                text = f"odometry jumped {math.hypot(step[0], step[1]):.2f} m in {dt_s:.2f} s; relocalizing"
            self.filter.scatter(c.reappear_random_frac, c.reappear_sigma_xy_m, c.reappear_sigma_theta_rad)
            if self.ambiguity is not None:
                self.ambiguity.reset()
            notices.append(self._set_converged(False, text))
        self.odom_history.append((msg.stamp_ns, pose))
        return [n for n in notices if n is not None]

    def on_other_robot_pose(self, msg: PoseEstimate) -> None:
        """Another robot's published pose: while it is converged on this map, its body is a known obstacle
        in this robot's sonar view (ignored when `other_robots` is off, and for this robot's own pose)."""
        if self.body_caster is None or msg.robot_id == self.robot_id:
            return
        if msg.converged and msg.map_id == self.prior_map.name[:64]:
            self.other_robots[msg.robot_id] = msg
        else:
            self.other_robots.pop(msg.robot_id, None)

    def other_robot_bodies(self, stamp_ns: int) -> np.ndarray | None:
        """The other robots as circles (K, 3: x m, y m, radius m) from poses no older than the limit."""
        if not self.other_robots:
            return None
        c = self.config
        radius = c.other_robot_radius_m or self.robot.radius_m
        max_age_ns = int(c.other_robot_max_age_s * 1e9)
        bodies = [
            (p.x_m, p.y_m, radius)
            for p in self.other_robots.values()
            if abs(stamp_ns - p.stamp_ns) <= max_age_ns
        ]
        return np.array(bodies, dtype=np.float64) if bodies else None

    def on_sonar(self, msg: Sonar) -> tuple[PoseEstimate | None, list[Notice]]:
        """Take a sonar message's readings (of the sonar set); run a filter update when enough are fresh."""
        self.stats.sonar_messages += 1
        if not self.odom_history:
            return None, [self._drop("sonar before any odometry")]
        max_range = min(msg.max_range_m, self.max_range_m)
        cycle_s = self.config.sonar_cycle_s
        for array in sorted({i // 8 for i in self.mounts}):  # a board fires its array of 8 in turn
            self._take_readings(
                msg,
                [(i, r) for i, r in msg.ranges_m.items() if i in self.mounts and i // 8 == array],
                max_range,
                cycle_s,
            )
        if not self._enough_beams(msg.stamp_ns):
            return None, []
        return self._update(msg.stamp_ns)

    def _enough_beams(self, stamp_ns: int) -> bool:
        """A configured number of fresh beams, or else every sonar of the set still heard from (within 2 s:
        a robot without a rear ring, or with a dead transducer, still gets updates)."""
        if self.min_beams is not None:
            return len(self.pending) >= self.min_beams
        heard = {i for i, t in self.last_heard_ns.items() if stamp_ns - t < 2_000_000_000}
        return len(self.pending) >= min(8, len(self.mounts)) and heard <= self.pending.keys()

    def _take_readings(
        self, msg: Sonar, readings: list[tuple[int, float]], max_range: float, cycle_s: float | None
    ) -> None:
        """One sonar array's readings of a SIP, each placed where the robot was when it fired."""
        for j, (index, range_m) in enumerate(readings):
            if range_m < self.robot.sonar_min_range_m:
                continue
            # A SIP lists each array's readings in firing order, one every cycle; the last fired within one
            # cycle before the stamp.
            age_s = 0.0 if cycle_s is None else (len(readings) - 1 - j + 0.5) * cycle_s
            reading_pose = self._odom_at(msg.stamp_ns - int(age_s * 1e9))
            self.pending[index] = (min(range_m, max_range), reading_pose)
            self.last_heard_ns[index] = msg.stamp_ns

    # ---------------------------------------------------------------------------------------- the cycle
    def _update(self, stamp_ns: int) -> tuple[PoseEstimate | None, list[Notice]]:
        c = self.config
        now = self.odom_history[-1][1]
        delta = relative(self.filter_odom, now)
        if (
            self.stats.updates
            and math.hypot(delta[0], delta[1]) < c.gate_distance_m
            and abs(delta[2]) < (c.gate_angle_rad or math.inf)
        ):
            self.stats.gated += 1
            self.pending.clear()
            return None, []
        # Each reading's sonar pose in the robot frame now: where the robot was then, relative to now.
        indices = sorted(self.pending)
        mounts = np.array(
            [compose(relative(now, self.pending[i][1]), self.mounts[i]) for i in indices], dtype=np.float64
        )
        ranges = np.array([self.pending[i][0] for i in indices])
        self.pending.clear()
        self.filter_odom = now
        bodies = self.other_robot_bodies(stamp_ns)
        est = self.filter.step(delta, mounts, ranges, bodies)
        self.stats.updates += 1
        pose = np.array([[est.x_m, est.y_m, est.theta_rad]])
        map_ranges = self.caster.cast_poses(pose, mounts)[0]
        expected = map_ranges
        if bodies is not None and self.body_caster is not None:
            expected = np.minimum(map_ranges, self.body_caster.cast_poses(pose, mounts, bodies)[0])
        if self.ambiguity is not None:
            # The history is matched against the map alone: beams another robot explains stay out of it.
            explained = (expected < map_ranges) & (np.abs(ranges - expected) <= self.config.fit_tol_m)
            self.ambiguity.record(now, mounts[~explained], ranges[~explained])
        notices = self._assess(est, expected, ranges, self._jump_m(est, delta))
        self.last_estimate = est
        return self.pose_message(stamp_ns, est), [n for n in notices if n is not None]

    def _jump_m(self, est: Estimate, odom_delta: Pose2) -> float:
        """How far the estimate landed from the previous one carried by the odometry since."""
        last = self.last_estimate
        if last is None:
            return 0.0
        x, y, _ = compose((last.x_m, last.y_m, last.theta_rad), odom_delta)
        return math.hypot(est.x_m - x, est.y_m - y)

    def _assess(
        self, est: Estimate, expected: np.ndarray, ranges: np.ndarray, jump_m: float = 0.0
    ) -> list[Notice | None]:
        """Update fit (readings against the `expected` ranges from the estimate), confidence and the
        converged flag; relocalize after being lost for long."""
        c = self.config
        agree = float(np.mean(np.abs(expected - ranges) <= c.fit_tol_m))
        self.fit_ema += c.fit_ema_alpha * (agree - self.fit_ema)
        self.confidence = float(np.clip(est.mass * self.fit_ema, 0.0, 1.0))
        std_xy = math.sqrt(max(0.0, est.covariance[0, 0] + est.covariance[1, 1]))
        std_th = math.sqrt(max(0.0, est.covariance[2, 2]))
        tight = std_xy <= c.converge_max_std_xy_m and std_th <= c.converge_max_std_theta_rad
        notices: list[Notice | None] = []
        self.held_updates = self.held_updates + 1 if self.confidence >= c.converge_confidence and tight else 0
        jumped = c.lose_jump_m is not None and jump_m > c.lose_jump_m
        if jumped:
            self.held_updates = 0  # a mode that just took over has to hold first
        unambiguous, rival_leads = self._ambiguity_test(est)
        if not self.converged and self.held_updates >= c.converge_hold_updates:
            if unambiguous:
                text = f"converged (confidence {self.confidence:.2f})"
                if self.verdict is not None:
                    v = self.verdict
                    text += f", fits the last {v.beams} beams {v.lead:.2f} better than any mirror pose"
                notices.append(self._set_converged(True, text))
            else:
                self.stats.ambiguous_holds += 1
        elif self.converged and (self.confidence < c.lose_confidence or not tight):
            notices.append(self._set_converged(False, f"lost (confidence {self.confidence:.2f})"))
        elif self.converged and jumped:
            notices.append(self._set_converged(False, f"lost (the estimate jumped {jump_m:.1f} m)"))
        elif self.converged and rival_leads:
            notices.append(self._set_converged(False, "lost (another pose explains the recent sonar better)"))
        if rival_leads and self.updates_since_takeover >= c.ambiguity_min_history:
            self._take_over_rival()
        # A belief that explains the readings poorly for long is probably a wrong mode: re-spread part of it.
        self.lost_updates = self.lost_updates + 1 if self.fit_ema < c.relocalize_fit else 0
        if c.relocalize_lost_updates and self.lost_updates >= c.relocalize_lost_updates:
            self.filter.scatter(c.relocalize_random_frac, 0.0, 0.0)
            self.stats.relocalizations += 1
            self.lost_updates = 0
        return notices

    def _ambiguity_test(self, est: Estimate) -> tuple[bool, bool]:
        """(the estimate leads every rival pose on the history by the margin, a rival leads the estimate)."""
        amb = self.ambiguity
        if amb is None:
            return True, False
        c = self.config
        self.updates_since_takeover += 1
        self.updates_since_check += 1
        converging = not self.converged and self.held_updates >= c.converge_hold_updates
        if self.updates_since_check < (
            min(2, c.ambiguity_check_every) if converging else c.ambiguity_check_every
        ):
            return False, False
        self.updates_since_check = 0
        self.verdict = amb.verdict((est.x_m, est.y_m, est.theta_rad), self.filter_odom)
        if self.verdict is None:
            return False, False
        unambiguous = len(amb.history) >= c.ambiguity_min_history and self.verdict.lead >= c.ambiguity_margin
        # A tracked pose needs a clearer rival to give way, on tests in a row: in company (other robots,
        # people in sonar view) an image of the right pose leads it by up to ~0.1 now and then.
        if not self.converged:
            self.rival_checks = 0
            return unambiguous, self.verdict.lead <= -c.ambiguity_replace_margin
        self.rival_checks = (
            self.rival_checks + 1 if self.verdict.lead <= -c.ambiguity_replace_margin_converged else 0
        )
        return unambiguous, self.rival_checks >= c.ambiguity_converged_checks

    def _take_over_rival(self) -> None:
        """Move a share of the belief next to the rival pose (a wrong mode gets replaced)."""
        pf, (x, y, theta) = self.filter, self.verdict.rival_pose
        n_move = int(round(self.config.ambiguity_replace_frac * pf.n))
        pick = pf.rng.choice(pf.n, size=n_move, replace=False)
        pf.particles[pick] = np.column_stack(
            [
                pf.rng.normal(x, 0.1, n_move),
                pf.rng.normal(y, 0.1, n_move),
                wrap(pf.rng.normal(theta, 0.05, n_move)),
            ]
        )
        pf.weights = np.full(pf.n, 1.0 / pf.n)
        self.held_updates = 0
        self.updates_since_takeover = 0
        self.stats.rival_takeovers += 1

    # ------------------------------------------------------------------------------------------ outputs
    def pose_message(self, stamp_ns: int, est: Estimate) -> PoseEstimate:
        """The estimate as a bus message."""
        return PoseEstimate(
            stamp_ns=stamp_ns,
            robot_id=self.robot_id,
            map_id=self.prior_map.name[:64],
            x_m=est.x_m,
            y_m=est.y_m,
            theta_rad=est.theta_rad,
            covariance=tuple(float(v) for v in est.covariance.ravel()),
            converged=self.converged,
            confidence=self.confidence,
            n_particles=self.filter.n,
        )

    def particle_cloud(self, stamp_ns: int, max_points: int = 300) -> ParticleCloud:
        """A random subset of the particles (for display)."""
        pf = self.filter
        pick = np.arange(pf.n) if pf.n <= max_points else pf.rng.choice(pf.n, max_points, replace=False)
        pts = pf.particles[pick]
        w = pf.weights[pick]
        return ParticleCloud(
            stamp_ns=stamp_ns,
            robot_id=self.robot_id,
            particles=tuple((float(x), float(y), float(t)) for x, y, t in pts),
            weights=tuple(float(v) for v in w / max(float(w.sum()), 1e-300)),
        )

    # ------------------------------------------------------------------------------------------ helpers
    def _odom_at(self, stamp_ns: int) -> Pose2:
        """Odometry pose at a stamp, interpolated in the history (clamped to its ends)."""
        hist = self.odom_history
        if stamp_ns >= hist[-1][0] or len(hist) == 1:
            return hist[-1][1]
        if stamp_ns <= hist[0][0]:
            return hist[0][1]
        for (t0, p0), (t1, p1) in zip(list(hist)[-2::-1], list(hist)[:0:-1], strict=True):
            if t0 <= stamp_ns <= t1:
                f = (stamp_ns - t0) / (t1 - t0)
                d = relative(p0, p1)
                return compose(p0, (f * d[0], f * d[1], f * d[2]))
        return hist[-1][1]

    def _drift_to(self, pose: Pose2) -> None:
        """Apply the odometry since the last update up to `pose` (before odometry restarts)."""
        if self.filter_odom is not None:
            self.filter.drift(*relative(self.filter_odom, pose))
        self.filter_odom = pose

    def _set_converged(self, value: bool, text: str) -> Notice | None:
        if value == self.converged:
            return None
        self.converged = value
        if value:
            return Notice(EventKind.LOCALIZATION_OK, text, "info")
        return Notice(EventKind.LOCALIZATION_LOST, text, "warning")

    def _drop(self, reason: str) -> Notice:
        self.stats.dropped[reason] = self.stats.dropped.get(reason, 0) + 1
        return Notice(None, reason, drop_reason=reason)
