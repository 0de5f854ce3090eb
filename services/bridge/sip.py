"""Robot -> client packets: the standard SIP (§5) and the CONFIG packet (§7), in SI units.

The model's conversion factors (deploy/robots/<model>.yaml) turn native units into metres and radians.
Anything a checksum-valid packet cannot mean (too short, sonar list past the end, a sonar number the model
does not have) raises `SipError`: the caller drops the whole packet rather than publish part of it.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass

from schemas.robot_model import RobotModel

SIP_MIN_BYTES = 19  # fields 1-11 with a sonar count of 0
_FIXED = struct.Struct(
    "<HHhhhBHhHBB"
)  # XPOS YPOS THPOS LVEL RVEL BATTERY STALLBUMP CONTROL FLAGS COMPASS NSONAR
_U16 = struct.Struct("<H")
_S16 = struct.Struct("<h")
_TWO_PI = 2.0 * math.pi
_TENTH_DEG_RAD = math.pi / 1800.0

FLAG_MOTORS_ON = 0x0001
FLAG_SONAR_MASK = 0x001E
FLAG_ESTOP = 0x0020


class SipError(ValueError):
    """A packet that does not parse as what its type byte says."""


def wrap_angle(theta_rad: float) -> float:
    """An angle folded into [-pi, pi)."""
    return (theta_rad + math.pi) % (2.0 * math.pi) - math.pi


@dataclass(slots=True)
class Sip:
    """One standard SIP. Positions stay in raw 15-bit counts: only the integrator may unwrap them."""

    x_counts: int
    y_counts: int
    theta_rad: float
    left_mps: float
    right_mps: float
    v_mps: float
    omega_radps: float
    battery_v: float
    left_stall: bool
    right_stall: bool
    front_bumpers: int
    rear_bumpers: int
    motors_enabled: bool
    sonar_on: bool
    estop_pressed: bool
    sonar_ranges_m: dict[int, float]
    charge_state: int | None = None


class SipDecoder:
    """Decodes SIPs for one robot model (its conversion factors and sonar numbers, looked up once)."""

    def __init__(self, model: RobotModel) -> None:
        self.model = model
        self.known_sonars = frozenset(s.index for s in model.sonars)
        self._range_conv_m = model.range_conv_mm_per_unit / 1000.0
        self._vel_conv_m = model.vel_conv / 1000.0
        self._diff = model.vel_conv / 2.0 * model.diff_conv
        self._angle_conv = model.angle_conv_rad_per_unit
        self._sonar_structs: dict[int, struct.Struct] = {}

    def decode(self, data: bytes) -> Sip:
        """Decode a SIP's data (the bytes after the 0x32/0x33 type byte); raises `SipError` if malformed."""
        n = len(data)
        if n < SIP_MIN_BYTES:
            raise SipError(f"SIP of {n} bytes is shorter than the {SIP_MIN_BYTES} required")
        x, y, th, lvel, rvel, battery_dv, stall_bump, _control, flags, _compass, n_sonar = _FIXED.unpack_from(
            data
        )
        pos = SIP_MIN_BYTES
        end = pos + 3 * n_sonar
        if end > n:
            raise SipError(f"SIP says {n_sonar} sonar readings but has room for {(n - pos) // 3}")
        ranges: dict[int, float] = {}
        if n_sonar:
            st = self._sonar_structs.get(n_sonar)
            if st is None:
                st = self._sonar_structs[n_sonar] = struct.Struct("<" + "BH" * n_sonar)
            flat = st.unpack_from(data, pos)
            numbers = flat[0::2]
            if not self.known_sonars.issuperset(numbers):
                bad = sorted(set(numbers) - self.known_sonars)
                raise SipError(
                    f"SIP sonar number {bad[0]} is not one of the model's {len(self.known_sonars)}"
                )
            conv = self._range_conv_m
            ranges = {number: value * conv for number, value in zip(numbers, flat[1::2], strict=True)}
        # Optional trailing fields (#13 on), each read only if its bytes are there, as ARIA does.
        rest = n - end
        battery_x10 = charge_state = rotvel_tenth_deg = None
        if rest >= 7:  # GRIPSTATE ANPORT ANALOG DIGIN DIGOUT, then BATTERYX10
            (battery_x10,) = _U16.unpack_from(data, end + 5)
            if rest >= 8:
                charge_state = data[end + 7]
            if rest >= 10:
                (rotvel_tenth_deg,) = _S16.unpack_from(data, end + 8)
        left_mps = lvel * self._vel_conv_m
        right_mps = rvel * self._vel_conv_m
        if rotvel_tenth_deg is not None:
            omega = rotvel_tenth_deg * _TENTH_DEG_RAD
        else:
            omega = (rvel - lvel) * self._diff
        lo, hi = stall_bump & 0xFF, stall_bump >> 8
        return Sip(
            x & 0x7FFF,
            y & 0x7FFF,
            (th * self._angle_conv + math.pi) % _TWO_PI - math.pi,
            left_mps,
            right_mps,
            (left_mps + right_mps) / 2.0,
            omega,
            (battery_x10 if battery_x10 is not None else battery_dv) / 10.0,
            bool(lo & 1),
            bool(hi & 1),
            hi >> 1,
            lo >> 1,
            bool(flags & FLAG_MOTORS_ON),
            bool(flags & FLAG_SONAR_MASK),
            bool(flags & FLAG_ESTOP),
            ranges,
            charge_state,
        )


def parse_sip(data: bytes, model: RobotModel) -> Sip:
    """Decode one SIP's data with `model`'s conversion factors (see `SipDecoder` to decode many)."""
    return SipDecoder(model).decode(data)


@dataclass(frozen=True, slots=True)
class RobotConfig:
    """The fields of a CONFIG packet (§7) the bridge uses; native units as the firmware reports them."""

    robot_class: str
    subclass: str
    serial: str
    rot_vel_top_deg_s: int
    trans_vel_top_mm_s: int
    name: str
    sip_cycle_ms: int
    host_baud_code: int
    watchdog_ms: int
    rot_vel_max_deg_s: int
    trans_vel_max_mm_s: int
    rot_accel_deg_s2: int
    rot_decel_deg_s2: int
    trans_accel_mm_s2: int
    trans_decel_mm_s2: int
    autobaud: int
    firmware: str


class _Reader:
    """Reads CONFIG fields in order; past the end it yields zeros and empty strings, as ARIA does."""

    def __init__(self, data: bytes) -> None:
        self.data = data
        self.pos = 0

    def u8(self) -> int:
        if self.pos + 1 > len(self.data):
            self.pos = len(self.data)
            return 0
        self.pos += 1
        return self.data[self.pos - 1]

    def u16(self) -> int:
        if self.pos + 2 > len(self.data):
            self.pos = len(self.data)
            return 0
        (v,) = struct.unpack_from("<H", self.data, self.pos)
        self.pos += 2
        return v

    def s16(self) -> int:
        v = self.u16()
        return v - 0x10000 if v & 0x8000 else v

    def string(self) -> str:
        end = self.data.find(b"\x00", self.pos)
        if end < 0:
            end = len(self.data)
        text = self.data[self.pos : end].decode("latin-1")
        self.pos = min(end + 1, len(self.data))
        return text

    def skip(self, *sizes: int) -> None:
        for size in sizes:
            (self.u8 if size == 1 else self.u16)()


def parse_config(data: bytes) -> RobotConfig:
    """Decode a CONFIG packet's data (after the 0x20 type byte); fields past the end read as 0 / ""."""
    if not data:
        raise SipError("empty CONFIG packet")
    r = _Reader(data)
    robot_class, subclass, serial = r.string(), r.string(), r.string()
    r.skip(1)
    rot_vel_top, trans_vel_top = r.u16(), r.u16()
    r.skip(2, 2, 2)  # RotAccelTop TransAccelTop PwmMax
    name = r.string()
    sip_cycle, host_baud = r.u8(), r.u8()
    r.skip(1, 2, 2, 1, 2, 2)  # aux1 baud, gripper, front sonar, rear sonar, low battery, revcount
    watchdog = r.u16()
    r.skip(1, 2, 2, 2, 2)  # normal MPacs, stallval, stallcount, joyvel, joyrotvel
    rot_vel_max, trans_vel_max = r.u16(), r.u16()
    rot_accel, rot_decel = r.u16(), r.u16()
    r.skip(2, 2, 2)  # RotKP RotKV RotKI
    trans_accel, trans_decel = r.u16(), r.u16()
    r.skip(2, 2, 2, 1, 1, 1, 1)  # TransKP KV KI, front bumps, rear bumps, charger, sonar cycle
    autobaud = r.u8()
    r.skip(1)  # gyro type
    r.s16()  # drift factor
    r.skip(1, 1, 2, 2)  # aux2, aux3 baud, ticks/mm, shutdown voltage
    firmware = r.string()
    return RobotConfig(
        robot_class=robot_class,
        subclass=subclass,
        serial=serial,
        rot_vel_top_deg_s=rot_vel_top,
        trans_vel_top_mm_s=trans_vel_top,
        name=name,
        sip_cycle_ms=sip_cycle,
        host_baud_code=host_baud,
        watchdog_ms=watchdog,
        rot_vel_max_deg_s=rot_vel_max,
        trans_vel_max_mm_s=trans_vel_max,
        rot_accel_deg_s2=rot_accel,
        rot_decel_deg_s2=rot_decel,
        trans_accel_mm_s2=trans_accel,
        trans_decel_mm_s2=trans_decel,
        autobaud=autobaud,
        firmware=firmware,
    )


def parse_sync2(data: bytes) -> tuple[str, str, str]:
    """The (name, class, subclass) NUL-terminated strings of a SYNC2 reply's data."""
    parts = data.split(b"\x00")
    if len(parts) < 3:
        raise SipError("SYNC2 reply does not hold name, class and subclass")
    name, cls, sub = (p.decode("latin-1") for p in parts[:3])
    return name, cls, sub.lower()
