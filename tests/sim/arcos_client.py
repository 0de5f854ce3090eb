"""An independent ARCOS client for the simulator tests, written from ../shared/reference/arcos-protocol.md
(it imports nothing from `sim`): packet building, a blocking packet reader, SIP and CONFIG decoding, and
ARIA's 15-bit position unwrapping."""

from __future__ import annotations

import socket
import struct
import time
from dataclasses import dataclass


def ref_checksum(body: bytes) -> int:
    """§1: big-endian word sum over type + data, an odd last byte XORed in."""
    c, i, n = 0, 0, len(body)
    while n > 1:
        c = (c + ((body[i] << 8) | body[i + 1])) & 0xFFFF
        i += 2
        n -= 2
    if n == 1:
        c ^= body[i]
    return c


def pkt(cmd: int, data: bytes = b"") -> bytes:
    """A client->robot packet."""
    body = bytes([cmd]) + data
    c = ref_checksum(body)
    return b"\xfa\xfb" + bytes([len(body) + 2]) + body + bytes([c >> 8, c & 0xFF])


def cmd_int(cmd: int, value: int) -> bytes:
    """§2 comInt: 0x3B/0x1B sign byte then |value| as u16 little-endian."""
    return pkt(cmd, bytes([0x3B if value >= 0 else 0x1B]) + struct.pack("<H", abs(value)))


def cmd_vel2(left_units: int, right_units: int) -> bytes:
    """§3 VEL2: com2Bytes(left, right) = comInt of the signed short (left << 8) + (right & 0xff)."""
    v = ((left_units & 0xFF) << 8) | (right_units & 0xFF)
    if v >= 0x8000:
        v -= 0x10000
    return cmd_int(32, v)


class PacketReader:
    """Reads robot->client packets from `recv(n)` (a socket's or serial port's) and checks their checksums."""

    def __init__(self, recv, eof_on_empty: bool = True) -> None:
        self._recv = recv
        self.eof_on_empty = eof_on_empty  # a socket's b"" is EOF; a serial port's is a timeout
        self.buf = bytearray()
        self.bad = 0

    def next(self, timeout_s: float = 1.0) -> tuple[int, bytes] | None:
        """The next valid packet (type, data) or None after `timeout_s`."""
        deadline = time.monotonic() + timeout_s
        while True:
            got = self._take()
            if got is not None:
                return got
            try:
                data = self._recv(4096)
            except (TimeoutError, BlockingIOError):
                data = None
            if data:
                self.buf += data
                continue
            if (data == b"" and self.eof_on_empty) or time.monotonic() > deadline:
                return None

    def _take(self) -> tuple[int, bytes] | None:
        buf = self.buf
        while True:
            i = buf.find(b"\xfa\xfb")
            if i < 0:
                return None
            del buf[:i]
            if len(buf) < 3 or len(buf) < 3 + buf[2]:
                return None
            n = buf[2]
            body, ck = bytes(buf[3 : 1 + n]), (buf[1 + n] << 8) | buf[2 + n]
            if ref_checksum(body) != ck:
                self.bad += 1
                del buf[:2]
                continue
            del buf[: 3 + n]
            return body[0], body[1:]

    def next_of(self, ptype: int | tuple[int, ...], timeout_s: float = 1.0) -> bytes | None:
        """Data of the next packet of the given type(s), skipping others."""
        types = (ptype,) if isinstance(ptype, int) else ptype
        deadline = time.monotonic() + timeout_s
        while (left := deadline - time.monotonic()) > 0:
            got = self.next(left)
            if got is None:
                return None
            if got[0] in types:
                return got[1]
        return None


@dataclass
class Sip:
    """A decoded standard SIP in raw units (§5)."""

    xpos: int
    ypos: int
    thpos: int
    lvel: int
    rvel: int
    battery: int
    stall_bumpers: int
    control: int
    flags: int
    compass: int
    sonar: dict[int, int]
    tail: bytes

    @property
    def left_stall(self) -> bool:
        return bool(self.stall_bumpers & 0x0001)

    @property
    def right_stall(self) -> bool:
        return bool(self.stall_bumpers & 0x0100)


def decode_sip(data: bytes) -> Sip:
    """Fields 1-12 of §5 (little-endian), the rest kept raw."""
    x, y, th, lv, rv, bat, stall, ctrl, flags, compass, count = struct.unpack_from("<HHhhhBHhHBB", data, 0)
    off = 19
    sonar = {}
    for _ in range(count):
        num, rng = struct.unpack_from("<BH", data, off)
        sonar[num] = rng
        off += 3
    return Sip(x, y, th, lv, rv, bat, stall, ctrl, flags, compass, sonar, data[off:])


def decode_config(data: bytes) -> dict[str, object]:
    """The leading CONFIG fields (§7) up to the watchdog and the velocity maxima."""
    fields: dict[str, object] = {}
    off = 0

    def cstr() -> str:
        nonlocal off
        end = data.index(0, off)
        s = data[off:end].decode()
        off = end + 1
        return s

    def u(fmt: str) -> int:
        nonlocal off
        v = struct.unpack_from("<" + fmt, data, off)[0]
        off += struct.calcsize(fmt)
        return v

    fields["type"], fields["subtype"], fields["serial"] = cstr(), cstr(), cstr()
    u("B")
    fields["rot_vel_top"], fields["trans_vel_top"] = u("H"), u("H")
    u("H"), u("H"), u("H")
    fields["name"] = cstr()
    fields["sip_cycle"], _, _ = u("B"), u("B"), u("B")
    u("H"), u("H"), u("B"), u("H"), u("H")
    fields["watchdog_ms"] = u("H")
    u("B"), u("H"), u("H"), u("H"), u("H")
    fields["rot_vel_max"], fields["trans_vel_max"] = u("H"), u("H")
    fields["rot_accel"], fields["rot_decel"] = u("H"), u("H")
    u("H"), u("H"), u("H")
    fields["trans_accel"], fields["trans_decel"] = u("H"), u("H")
    return fields


class Unwrapper:
    """ARIA's position integration: 15-bit values, a jump beyond ±0x1000 is a wrap (§5 field 1)."""

    def __init__(self) -> None:
        self.last: int | None = None
        self.total = 0

    def add(self, raw: int) -> int:
        raw &= 0x7FFF
        if self.last is not None:
            d = raw - self.last
            if d > 0x1000:
                d -= 0x8000
            elif d < -0x1000:
                d += 0x8000
            self.total += d
        else:
            self.total = raw
        self.last = raw
        return self.total


def connect_and_open(port: int, timeout_s: float = 2.0) -> tuple[socket.socket, PacketReader, bytes]:
    """TCP connect, SYNC0/1/2, OPEN 1; returns the socket, its reader and the SYNC2 reply data."""
    sock = socket.create_connection(("127.0.0.1", port), timeout=timeout_s)
    sock.settimeout(0.2)
    reader = PacketReader(sock.recv)
    sync2 = b""
    for n in (0, 1, 2):
        sock.sendall(pkt(n))
        got = reader.next(timeout_s)
        assert got is not None and got[0] == n, f"no SYNC{n} reply (got {got})"
        if n == 2:
            sync2 = got[1]
    sock.sendall(cmd_int(1, 1))
    return sock, reader, sync2
