"""ARCOS packets, robot side: framing, checksum, a byte-stream packet parser, and the packets a robot sends
(SYNC replies, standard SIP 0x32, CONFIG 0x20). Facts from ../shared/reference/arcos-protocol.md §1-§7.
"""

from __future__ import annotations

import math
import struct
from collections import Counter
from collections.abc import Iterable

from schemas.robot_model import RobotModel

HEADER = b"\xfa\xfb"
MAX_COUNT = 249  # count byte; the spec says 200 bytes per packet, stay lenient on input
INT_ARG, NINT_ARG, STR_ARG = 0x3B, 0x1B, 0x2B
SIP_TYPE = 0x32
CONFIG_TYPE = 0x20
GAP_TIMEOUT_S = 0.1  # ARIA drops a partial packet after 100 ms without data


def checksum(body: bytes) -> int:
    """ARCOS checksum of type byte + data: big-endian 16-bit word sum, an odd last byte XORed in."""
    c = 0
    n = len(body)
    i = 0
    while n > 1:
        c = (c + ((body[i] << 8) | body[i + 1])) & 0xFFFF
        i += 2
        n -= 2
    if n == 1:
        c ^= body[i]
    return c


def frame(packet_type: int, data: bytes = b"") -> bytes:
    """A complete packet: header, count, type, data, checksum."""
    body = bytes([packet_type]) + data
    c = checksum(body)
    return HEADER + bytes([len(body) + 2]) + body + bytes([(c >> 8) & 0xFF, c & 0xFF])


class PacketParser:
    """Splits a byte stream into (type, data) packets; everything malformed is skipped and counted.

    Counters: `garbage_bytes` (bytes outside any packet), `bad_checksum`, `bad_count` (count byte < 3),
    `truncated` (a partial packet followed by more than 100 ms of silence).
    """

    def __init__(self, counters: Counter[str] | None = None) -> None:
        self.counters: Counter[str] = counters if counters is not None else Counter()
        self._buf = bytearray()
        self._last_data_s = 0.0

    def feed(self, data: bytes, now_s: float) -> list[tuple[int, bytes]]:
        """Add received bytes (at time `now_s`); returns the complete, valid packets found."""
        found = self.expire(now_s)
        if data:
            self._buf += data
            self._last_data_s = now_s
        return found + self._parse()

    def expire(self, now_s: float) -> list[tuple[int, bytes]]:
        """Drop a partial packet older than the gap timeout; returns any packets found behind it."""
        found: list[tuple[int, bytes]] = []
        if self._buf and now_s - self._last_data_s > GAP_TIMEOUT_S:
            self.counters["truncated"] += 1
            del self._buf[0]
            found += self._parse()
            while self._buf:  # what is left is as old as the truncated packet: skip it byte by byte
                self.counters["garbage_bytes"] += 1
                del self._buf[0]
                found += self._parse()
        return found

    @property
    def pending(self) -> int:
        """Bytes held while waiting for the rest of a packet."""
        return len(self._buf)

    def _parse(self) -> list[tuple[int, bytes]]:
        out: list[tuple[int, bytes]] = []
        buf = self._buf
        while buf:
            start = buf.find(0xFA)
            if start < 0:
                self.counters["garbage_bytes"] += len(buf)
                buf.clear()
                break
            if start:
                self.counters["garbage_bytes"] += start
                del buf[:start]
            if len(buf) < 2:
                break
            if buf[1] != 0xFB:
                self.counters["garbage_bytes"] += 1
                del buf[0]
                continue
            if len(buf) < 3:
                break
            count = buf[2]
            if count < 3 or count > MAX_COUNT:
                self.counters["bad_count"] += 1
                del buf[0]
                continue
            if len(buf) < 3 + count:
                break
            body = bytes(buf[3 : 1 + count])
            got = (buf[1 + count] << 8) | buf[2 + count]
            if checksum(body) != got:
                self.counters["bad_checksum"] += 1
                del buf[0]  # rescan: a good packet may start inside the bad one
                continue
            del buf[: 3 + count]
            out.append((body[0], body[1:]))
        return out


def int_arg(data: bytes, honour_sign: bool = True) -> int | None:
    """The value of an int argument (sign byte + u16 magnitude); None if too short."""
    if len(data) < 3:
        return None
    magnitude = data[1] | (data[2] << 8)
    return -magnitude if honour_sign and data[0] == NINT_ARG else magnitude


def _cstr(s: str) -> bytes:
    return s.encode("ascii", "replace") + b"\0"


def sync_reply(n: int, model: RobotModel) -> bytes:
    """Reply to SYNC0/1/2; SYNC2 carries name, class and subclass (MobileSim's)."""
    if n == 2:
        return frame(2, _cstr("MobileSim") + _cstr(model.robot_class) + _cstr(model.subclass))
    return frame(n)


def _s16(v: float) -> int:
    return max(-32768, min(32767, int(round(v))))


def _u8(v: float) -> int:
    return max(0, min(255, int(round(v))))


def _u16(v: float) -> int:
    return max(0, min(65535, int(round(v))))


def encode_sip(
    model: RobotModel,
    odom_x_m: float,
    odom_y_m: float,
    odom_theta_rad: float,
    left_mps: float,
    right_mps: float,
    omega_radps: float,
    left_stall: bool,
    right_stall: bool,
    motors_enabled: bool,
    sonar_enabled: bool,
    estop_pressed: bool,
    battery_v: float,
    sonar: Iterable[tuple[int, float]],
    tail: bool = True,
) -> bytes:
    """A standard SIP (type 0x32) in the model's native units; XPOS/YPOS keep 15 bits (they wrap)."""
    dist, ang = model.dist_conv_mm_per_unit, model.angle_conv_rad_per_unit
    x = int(round(odom_x_m * 1000.0 / dist)) & 0x7FFF
    y = int(round(odom_y_m * 1000.0 / dist)) & 0x7FFF
    th_units = int(round(math.atan2(math.sin(odom_theta_rad), math.cos(odom_theta_rad)) / ang))
    stall = (1 if left_stall else 0) | ((1 if right_stall else 0) << 8)
    flags = (0x01 if motors_enabled else 0) | (0x1E if sonar_enabled else 0) | (0x20 if estop_pressed else 0)
    readings = list(sonar)[:40]
    data = struct.pack(
        "<HHhhhBHhHBB",
        x,
        y,
        _s16(th_units),
        _s16(left_mps * 1000.0 / model.vel_conv),
        _s16(right_mps * 1000.0 / model.vel_conv),
        _u8(battery_v * 10),
        stall,
        0,
        flags,
        0,
        len(readings),
    )
    for index, range_m in readings:
        data += struct.pack("<BH", index, _u16(range_m * 1000.0 / model.range_conv_mm_per_unit))
    if tail:
        data += struct.pack(
            "<BBBBBHBhHhbb",
            0,  # gripstate
            0,  # anport
            0,  # analog
            0xFF,  # digin
            0xFF,  # digout
            _u16(battery_v * 10),
            0,  # charge state: not charging
            _s16(math.degrees(omega_radps) * 10),
            0,  # fault flags
            0,  # lateral velocity
            -127,  # temperature unknown
            0,  # state of charge unknown
        )
    return frame(SIP_TYPE, data)


def encode_config(
    model: RobotModel,
    max_v_mps: float,
    max_omega_radps: float,
    accel_mps2: float,
    decel_mps2: float,
    rot_accel_radps2: float,
    rot_decel_radps2: float,
    watchdog_ms: int,
    sonar_cycle_ms: float,
    sip_cycle_ms: int = 100,
) -> bytes:
    """The CONFIG packet (type 0x20), in ARIA's reading order up to the charge threshold (as MobileSim)."""
    deg = math.degrees
    front = 1 if any(s.index < 8 for s in model.sonars) else 0
    rear = 1 if any(s.index >= 8 for s in model.sonars) else 0
    d = _cstr(model.robot_class) + _cstr(model.subclass) + _cstr("SIM")
    d += struct.pack("<B", 0)
    d += struct.pack(
        "<HHHHH",
        _u16(deg(model.max_rot_vel_radps)),  # RotVelTop
        _u16(model.max_vel_mps * 1000),  # TransVelTop
        9999,  # RotAccelTop
        9999,  # TransAccelTop
        9999,  # PwmMax
    )
    d += _cstr("MobileSim")
    d += struct.pack(
        "<BBBHHBHHHBHHHH", sip_cycle_ms, 0, 0, 0, front, rear, 110, 0, watchdog_ms, 0, 0, 0, 0, 0
    )
    d += struct.pack(
        "<HHHHHHHHHHHH",
        _u16(deg(max_omega_radps)),  # RotVelMax
        _u16(max_v_mps * 1000),  # TransVelMax
        _u16(deg(rot_accel_radps2)),
        _u16(deg(rot_decel_radps2)),
        0, 0, 0,  # RotKP KV KI
        _u16(accel_mps2 * 1000),
        _u16(decel_mps2 * 1000),
        0, 0, 0,  # TransKP KV KI
    )  # fmt: skip
    d += struct.pack("<BBBBBBhBBHH", 0, 0, 0, _u8(sonar_cycle_ms), 0, 0, 0, 0, 0, 128, 0)
    d += _cstr("S.1")
    d += struct.pack("<HHBHHHHHH", 0, 0, 0, 0, 0, 0, 0, 0, 0)
    return frame(CONFIG_TYPE, d)
