"""The bridge's pure logic: odometry integration, message building, the command gate and schedule, link watch.

No sockets, no bus, no clock: every time is a `*_ns` argument the adapter passes in (the receipt time of a
SIP or command, or "now" at a control tick).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

from schemas.messages import Odometry, Sonar
from schemas.robot_model import RobotModel
from services.bridge import arcos
from services.bridge.sip import RobotConfig, Sip, wrap_angle

WRAP_COUNTS = 0x8000  # positions are 15-bit
WRAP_STEP_COUNTS = 0x1000  # ARIA: a change beyond this is taken as a wrap-around


def _signed15(counts: int) -> int:
    return counts - WRAP_COUNTS if counts >= WRAP_COUNTS // 2 else counts


@dataclass(frozen=True, slots=True)
class Pose2D:
    """A planar pose: metres and radians."""

    x_m: float
    y_m: float
    theta_rad: float

    def compose(self, other: Pose2D) -> Pose2D:
        """self ∘ other: `other` expressed in the frame `self` is expressed in."""
        c, s = math.cos(self.theta_rad), math.sin(self.theta_rad)
        return Pose2D(
            self.x_m + c * other.x_m - s * other.y_m,
            self.y_m + s * other.x_m + c * other.y_m,
            wrap_angle(self.theta_rad + other.theta_rad),
        )

    def inverse(self) -> Pose2D:
        """The pose that composes with this one to the identity."""
        c, s = math.cos(self.theta_rad), math.sin(self.theta_rad)
        return Pose2D(-c * self.x_m - s * self.y_m, s * self.x_m - c * self.y_m, wrap_angle(-self.theta_rad))


IDENTITY = Pose2D(0.0, 0.0, 0.0)


@dataclass
class OdometryIntegrator:
    """Turns the SIPs' 15-bit wrapping positions into a continuous pose (ARIA's processMotorPacket).

    Each SIP's change in raw counts is taken modulo 2^15: a change beyond ±0x1000 counts is a wrap-around.
    The heading is the robot's own (absolute, angle units -> rad). After `rebase()` (a reconnect: the robot
    may have reset its odometry) the next SIP is taken as no motion, so the published pose stays continuous.
    """

    model: RobotModel
    _last_counts: tuple[int, int] | None = None
    _robot_mm: tuple[float, float] = (0.0, 0.0)
    _offset: Pose2D = IDENTITY
    _last_pose: Pose2D | None = None
    _rebase_pending: bool = False

    def rebase(self) -> None:
        """Make the next SIP continue from the last pose instead of from the robot's own counts."""
        self._last_counts = None
        self._rebase_pending = self._last_pose is not None

    def update(self, sip: Sip) -> Pose2D:
        """Integrate one SIP; return the pose in the odometry frame."""
        conv = self.model.dist_conv_mm_per_unit
        if self._last_counts is None:
            x_mm, y_mm = _signed15(sip.x_counts) * conv, _signed15(sip.y_counts) * conv
        else:
            dx = _unwrap_step(sip.x_counts - self._last_counts[0])
            dy = _unwrap_step(sip.y_counts - self._last_counts[1])
            x_mm, y_mm = self._robot_mm[0] + dx * conv, self._robot_mm[1] + dy * conv
        self._last_counts = (sip.x_counts, sip.y_counts)
        self._robot_mm = (x_mm, y_mm)
        robot_pose = Pose2D(x_mm / 1000.0, y_mm / 1000.0, sip.theta_rad)
        if self._rebase_pending and self._last_pose is not None:
            self._offset = self._last_pose.compose(robot_pose.inverse())
            self._rebase_pending = False
        pose = self._offset.compose(robot_pose)
        self._last_pose = pose
        return pose


def _unwrap_step(delta_counts: int) -> int:
    if delta_counts > WRAP_STEP_COUNTS:
        return delta_counts - WRAP_COUNTS
    if delta_counts < -WRAP_STEP_COUNTS:
        return delta_counts + WRAP_COUNTS
    return delta_counts


def odometry_message(robot_id: str, stamp_ns: int, pose: Pose2D, sip: Sip) -> Odometry:
    """The Odometry message for one SIP, stamped at its receipt time."""
    return Odometry(
        stamp_ns=stamp_ns,
        robot_id=robot_id,
        x_m=pose.x_m,
        y_m=pose.y_m,
        theta_rad=pose.theta_rad,
        v_mps=sip.v_mps,
        omega_radps=sip.omega_radps,
        left_stall=sip.left_stall,
        right_stall=sip.right_stall,
        front_bumpers=sip.front_bumpers,
        rear_bumpers=sip.rear_bumpers,
        battery_v=sip.battery_v,
        motors_enabled=sip.motors_enabled,
        estop_pressed=sip.estop_pressed,
    )


def sonar_message(robot_id: str, stamp_ns: int, sip: Sip, max_range_m: float) -> Sonar | None:
    """The Sonar message of a SIP's fresh readings, or None when it has none."""
    if not sip.sonar_ranges_m:
        return None
    return Sonar(
        stamp_ns=stamp_ns, robot_id=robot_id, ranges_m=dict(sip.sonar_ranges_m), max_range_m=max_range_m
    )


# ---------------------------------------------------------------------------------------------- commands


@dataclass(frozen=True, slots=True)
class VelocityLimits:
    """The largest |v| and |ω| the bridge will send."""

    max_v_mps: float
    max_omega_radps: float


def velocity_limits(
    model: RobotModel, max_v_mps: float, max_omega_radps: float, config: RobotConfig | None = None
) -> VelocityLimits:
    """The tightest of the configured limits, the model's maxima and the firmware's CONFIG maxima."""
    v = min(max_v_mps, model.max_vel_mps)
    w = min(max_omega_radps, model.max_rot_vel_radps)
    if config is not None:
        if config.trans_vel_max_mm_s > 0:
            v = min(v, config.trans_vel_max_mm_s / 1000.0)
        if config.rot_vel_max_deg_s > 0:
            w = min(w, math.radians(config.rot_vel_max_deg_s))
    return VelocityLimits(max(0.0, v), max(0.0, w))


def clamp_velocity(v_mps: float, omega_radps: float, limits: VelocityLimits) -> tuple[float, float]:
    """(v, ω) clamped to ±limits; a non-finite value becomes 0."""
    v = v_mps if math.isfinite(v_mps) else 0.0
    w = omega_radps if math.isfinite(omega_radps) else 0.0
    return (
        max(-limits.max_v_mps, min(limits.max_v_mps, v)),
        max(-limits.max_omega_radps, min(limits.max_omega_radps, w)),
    )


StopReason = Literal["command", "no_command", "timeout", "estop"]


@dataclass(frozen=True, slots=True)
class Setpoint:
    """What the base should do now, and why."""

    v_mps: float
    omega_radps: float
    reason: StopReason

    @property
    def is_stop(self) -> bool:
        """True when the set-point is standing still."""
        return self.v_mps == 0.0 and self.omega_radps == 0.0


@dataclass
class CommandGate:
    """Turns velocity commands and e-stops into the set-point to drive with.

    A command holds for `timeout_ns` after its receipt; then the set-point is a stop. An engaged e-stop
    latches: it overrides every command until an e-stop with engaged=false clears it, and a command that
    arrived while it was latched is not resumed.
    """

    limits: VelocityLimits
    timeout_ns: int = 500_000_000
    _command: tuple[float, float] | None = None
    _command_ns: int | None = None
    estopped: bool = False
    estop_source: str = ""

    def command(self, v_mps: float, omega_radps: float, received_ns: int) -> None:
        """A velocity command arrived at `received_ns`."""
        if self.estopped:
            return
        self._command = clamp_velocity(v_mps, omega_radps, self.limits)
        self._command_ns = received_ns

    def estop(self, engaged: bool, source: str = "") -> bool:
        """An e-stop message; returns True if it changed the latch."""
        if engaged == self.estopped:
            return False
        self.estopped = engaged
        self.estop_source = source if engaged else ""
        self._command = None
        self._command_ns = None
        return True

    def setpoint(self, now_ns: int) -> Setpoint:
        """The set-point at `now_ns`."""
        if self.estopped:
            return Setpoint(0.0, 0.0, "estop")
        if self._command is None or self._command_ns is None:
            return Setpoint(0.0, 0.0, "no_command")
        if now_ns - self._command_ns > self.timeout_ns:
            return Setpoint(0.0, 0.0, "timeout")
        return Setpoint(self._command[0], self._command[1], "command")

    def set_limits(self, limits: VelocityLimits) -> None:
        """New limits (e.g. after a CONFIG packet); the held command is re-clamped."""
        self.limits = limits
        if self._command is not None:
            self._command = clamp_velocity(*self._command, limits)


DriveMode = Literal["vel_rvel", "vel2"]


@dataclass
class CommandSchedule:
    """Decides which packets to send at each control tick (ARIA's state reflection, with a hard stop).

    - A changed set-point is sent at once; a moving one is refreshed every `refresh_ns`.
    - Going from moving to a timeout or e-stop stop sends ESTOP (stop, overriding the deceleration) when
      `hard_stop` is set, then zero velocities; a stop is repeated `stop_repeats` times, then only PULSE
      keeps the link alive (every `pulse_ns`).
    """

    model: RobotModel
    mode: DriveMode = "vel_rvel"
    hard_stop: bool = True
    refresh_ns: int = 200_000_000
    pulse_ns: int = 500_000_000
    stop_repeats: int = 3
    _sent: tuple[int, int] | None = None
    _sent_ns: int | None = None
    _any_ns: int | None = None
    _stops_left: int = 0

    def wire_values(self, sp: Setpoint) -> tuple[int, int]:
        """The set-point in the units it goes on the wire: (mm/s, deg/s) or VEL2 (left, right) in mm/s."""
        if self.mode == "vel2":
            half_track_mm = 1.0 / self.model.diff_conv  # DiffConvFactor = 2 / wheel base (mm)
            v_mm = sp.v_mps * 1000.0
            d = sp.omega_radps * half_track_mm
            div = self.model.vel2_divisor_mm_s
            left = max(-128, min(127, round((v_mm - d) / div)))
            right = max(-128, min(127, round((v_mm + d) / div)))
            return int(left * div), int(right * div)
        return round(sp.v_mps * 1000.0), round(math.degrees(sp.omega_radps))

    def _motion(self, wire: tuple[int, int]) -> list[bytes]:
        if self.mode == "vel2":
            return [arcos.vel2(wire[0], wire[1], self.model.vel2_divisor_mm_s)]
        return [arcos.com_int(arcos.VEL, wire[0]), arcos.com_int(arcos.RVEL, wire[1])]

    def reset(self) -> None:
        """Forget what was sent (a new connection)."""
        self._sent = self._sent_ns = self._any_ns = None
        self._stops_left = 0

    def tick(self, sp: Setpoint, now_ns: int) -> list[bytes]:
        """The packets to send now for set-point `sp`."""
        wire = self.wire_values(sp)
        out: list[bytes] = []
        is_stop = wire == (0, 0)
        changed = wire != self._sent
        if changed:
            if is_stop and self.hard_stop and self._sent is not None and sp.reason in ("timeout", "estop"):
                out.append(arcos.com(arcos.ESTOP))
            out += self._motion(wire)
            self._stops_left = self.stop_repeats - 1 if is_stop else 0
        elif self._sent_ns is not None and now_ns - self._sent_ns >= self.refresh_ns:
            if not is_stop:
                out += self._motion(wire)
            elif self._stops_left > 0:
                out += self._motion(wire)
                self._stops_left -= 1
        if out:
            self._sent, self._sent_ns = wire, now_ns
        elif self._any_ns is None or now_ns - self._any_ns >= self.pulse_ns:
            out.append(arcos.com(arcos.PULSE))
        if out:
            self._any_ns = now_ns
        return out


# ---------------------------------------------------------------------------------------------- link


@dataclass
class LinkWatch:
    """Decides the link is lost when no SIP arrived for `timeout_ns` (default 2 s)."""

    timeout_ns: int = 2_000_000_000
    _last_sip_ns: int | None = None
    _since_ns: int | None = None

    def start(self, now_ns: int) -> None:
        """A new connection at `now_ns`: the clock for the first SIP starts."""
        self._since_ns = now_ns
        self._last_sip_ns = None

    def sip(self, received_ns: int) -> None:
        """A SIP arrived."""
        self._last_sip_ns = received_ns

    def lost(self, now_ns: int) -> bool:
        """True once no SIP has arrived for longer than the timeout."""
        ref = self._last_sip_ns if self._last_sip_ns is not None else self._since_ns
        return ref is not None and now_ns - ref > self.timeout_ns

    def age_s(self, now_ns: int) -> float | None:
        """Seconds since the last SIP, or None before the first."""
        return None if self._last_sip_ns is None else (now_ns - self._last_sip_ns) / 1e9
