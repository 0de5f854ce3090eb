"""ARCOS packet codec: framing, checksum, command encoders and a resynchronizing stream parser.

Facts from ../shared/reference/arcos-protocol.md §1-3: a packet is `FA FB count type data... ck_hi ck_lo`,
where count = len(type + data) + 2 and the checksum adds the bytes from the type byte on as big-endian
16-bit words, an odd trailing byte XORed into the low byte. Integers in the data are little-endian.
"""

from __future__ import annotations

import struct
from collections import deque
from dataclasses import dataclass, field

HEADER = b"\xfa\xfb"
MIN_COUNT = 3  # type byte + 2 checksum bytes
MAX_COUNT = 0xFF  # one byte; ARIA's 265-byte buffer holds any count a byte can say

# Argument-type bytes (ArRobotPacketSender).
INTARG = 0x3B
NINTARG = 0x1B
STRARG = 0x2B

# Command numbers (ArCommands.h), the ones the bridge uses.
SYNC0 = 0
SYNC1 = 1
SYNC2 = 2
PULSE = 0
OPEN = 1
CLOSE = 2
ENABLE = 4
SETA = 5
SETV = 6
SETO = 7
SETRV = 10
VEL = 11
CONFIG = 18
RVEL = 21
SETRA = 23
SONAR = 28
STOP = 29
VEL2 = 32
HOSTBAUD = 50
ESTOP = 55

# Packet types, robot -> client.
SIP_TYPES = frozenset((0x32, 0x33))
CONFIG_TYPE = 0x20
ENCODER_TYPE = 0x90
RESET_TYPES = frozenset((0xFE, 0xFF))

# HOSTBAUD argument for each rate (§3).
HOSTBAUD_CODES = {9600: 0, 19200: 1, 38400: 2, 57600: 3, 115200: 4}


class ArcosError(ValueError):
    """A command that cannot be encoded (argument out of range, string too long)."""


def checksum(body: bytes | bytearray | memoryview) -> int:
    """The ARCOS checksum of `body` (type byte + data): big-endian 16-bit word sum, odd byte XORed in."""
    n = len(body)
    even = n & ~1
    # sum of big-endian words = 256 * (sum of high bytes) + (sum of low bytes), modulo 2^16
    c = ((sum(body[0:even:2]) << 8) + sum(body[1:even:2])) & 0xFFFF
    if n & 1:
        c ^= body[n - 1]
    return c


def encode_packet(ptype: int, data: bytes = b"") -> bytes:
    """A framed packet: header, count, type byte, data, checksum (high byte first)."""
    if not 0 <= ptype <= 0xFF:
        raise ArcosError(f"packet type {ptype} is not a byte")
    body = bytes((ptype,)) + data
    count = len(body) + 2
    if count > MAX_COUNT:
        raise ArcosError(f"packet body of {len(body)} bytes is too long (count {count} > {MAX_COUNT})")
    c = checksum(body)
    return HEADER + bytes((count,)) + body + bytes((c >> 8, c & 0xFF))


def com(cmd: int) -> bytes:
    """A command with no argument (`com` in ARIA), e.g. SYNC0 = FA FB 03 00 00 00."""
    return encode_packet(cmd)


def com_int(cmd: int, value: int) -> bytes:
    """A command with an int argument: 0x3B (>= 0) or 0x1B (< 0), then |value| as u16 little-endian."""
    value = int(value)
    magnitude = abs(value)
    if magnitude > 0xFFFF:
        raise ArcosError(f"command {cmd} argument {value} does not fit in 16 bits")
    arg = INTARG if value >= 0 else NINTARG
    return encode_packet(cmd, struct.pack("<BH", arg, magnitude))


def com_2bytes(cmd: int, hi: int, lo: int) -> bytes:
    """`com2Bytes`: comInt of ((hi << 8) + (lo & 0xFF)) taken as a signed 16-bit value."""
    if not (-128 <= hi <= 127 and -128 <= lo <= 255):
        raise ArcosError(f"command {cmd} bytes ({hi}, {lo}) out of range")
    raw = ((hi << 8) + (lo & 0xFF)) & 0xFFFF
    signed = raw - 0x10000 if raw & 0x8000 else raw
    return com_int(cmd, signed)


def com_str(cmd: int, text: str | bytes) -> bytes:
    """A command with a string argument: 0x2B, length byte, the bytes, then a NUL (as ARIA's strToBuf)."""
    raw = text.encode("latin-1") if isinstance(text, str) else bytes(text)
    if len(raw) > 199:
        raise ArcosError(f"command {cmd} string of {len(raw)} bytes is longer than 199")
    return encode_packet(cmd, bytes((STRARG, len(raw))) + raw + b"\x00")


def vel2(left_mm_s: float, right_mm_s: float, divisor_mm_s: float = 20.0) -> bytes:
    """VEL2: high byte = left wheel, low byte = right wheel, each a signed byte in `divisor_mm_s` units."""
    left = max(-128, min(127, round(left_mm_s / divisor_mm_s)))
    right = max(-128, min(127, round(right_mm_s / divisor_mm_s)))
    return com_2bytes(VEL2, left, right)


def decode_int_arg(data: bytes) -> int:
    """The int argument of a command's data (arg-type byte + u16), as MobileSim decodes it."""
    if len(data) < 3:
        raise ArcosError("int argument needs 3 bytes")
    (magnitude,) = struct.unpack_from("<H", data, 1)
    return -magnitude if data[0] == NINTARG else magnitude


@dataclass(frozen=True, slots=True)
class Packet:
    """One checksum-valid packet: its type byte, the data after it (checksum stripped), and when its last
    byte was received (the `stamp_ns` given to `PacketParser.feed` with that byte, if any)."""

    ptype: int
    data: bytes
    stamp_ns: int | None = field(default=None, compare=False)

    def encode(self) -> bytes:
        """The packet's bytes on the wire."""
        return encode_packet(self.ptype, self.data)


@dataclass
class ParserStats:
    """What the parser threw away, by reason."""

    packets: int = 0
    bad_checksum: int = 0
    bad_count: int = 0
    stale_partial: int = 0
    garbage_bytes: int = 0

    @property
    def dropped(self) -> int:
        """Packets (or would-be packets) dropped."""
        return self.bad_checksum + self.bad_count + self.stale_partial


@dataclass
class PacketParser:
    """Splits a byte stream into packets, resynchronizing at the next `FA FB` after anything bad.

    A would-be packet whose count is impossible or whose checksum is wrong is dropped and the hunt for a
    header resumes one byte after its `FA`, so a valid packet that a corrupted one swallowed is still found.
    With `stamp_ns` given to `feed`, a partial packet left waiting longer than `gap_timeout_ns` (ARIA: 100 ms)
    is dropped the same way. Each packet carries the stamp of the `feed` call that brought its last byte,
    so a packet held back behind a corrupted one still gets its own receipt time.
    """

    gap_timeout_ns: int = 100_000_000
    stats: ParserStats = field(default_factory=ParserStats)
    _buf: bytearray = field(default_factory=bytearray, repr=False)
    _base: int = field(default=0, repr=False)  # stream offset of _buf[0]
    _chunks: deque[tuple[int, int]] = field(default_factory=deque, repr=False)  # (end offset, stamp_ns)
    _last_data_ns: int | None = field(default=None, repr=False)
    _drops: list[str] = field(default_factory=list, repr=False)

    def feed(self, data: bytes, stamp_ns: int | None = None) -> list[Packet]:
        """Add bytes received at `stamp_ns`; return the complete valid packets found, in order.

        `feed(b"", now_ns)` with no new data just lets a stale partial packet expire.
        """
        out: list[Packet] = []
        if (
            stamp_ns is not None
            and self._last_data_ns is not None
            and self._buf
            and stamp_ns - self._last_data_ns > self.gap_timeout_ns
        ):
            out += self._expire()
        if stamp_ns is not None and data:
            self._last_data_ns = stamp_ns
            self._chunks.append((self._base + len(self._buf) + len(data), stamp_ns))
        self._buf += data
        out += self._scan()
        return out

    def pending(self) -> int:
        """Bytes held waiting for the rest of a packet."""
        return len(self._buf)

    def reset(self) -> None:
        """Forget any partial packet (e.g. after reconnecting)."""
        self._consume(len(self._buf))
        self._last_data_ns = None

    def _expire(self) -> list[Packet]:
        # Every byte held arrived before the gap, so no partial packet among them can complete: drop each
        # one's header and rescan, keeping any complete packet found behind it.
        out: list[Packet] = []
        while True:
            start = self._buf.find(HEADER)
            if start < 0:
                self.stats.garbage_bytes += len(self._buf)
                self._consume(len(self._buf))
                return out
            self.stats.stale_partial += 1
            self._note("partial packet expired (gap in data)")
            self.stats.garbage_bytes += start + 1
            self._consume(start + 1)
            out += self._scan()

    def _consume(self, n: int) -> None:
        del self._buf[:n]
        self._base += n
        while self._chunks and self._chunks[0][0] <= self._base:
            self._chunks.popleft()

    def _stamp_of(self, end: int) -> int | None:
        target = self._base + end
        for chunk_end, stamp in self._chunks:
            if chunk_end >= target:
                return stamp
        return None

    def take_drops(self) -> list[str]:
        """The reasons for the drops since the last call (at most 1024 kept; the stats count them all)."""
        drops, self._drops = self._drops, []
        return drops

    def _note(self, reason: str) -> None:
        if len(self._drops) < 1024:
            self._drops.append(reason)

    def _scan(self) -> list[Packet]:
        buf = self._buf
        out: list[Packet] = []
        pos = 0
        n = len(buf)
        while True:
            start = buf.find(HEADER, pos)
            if start < 0:
                # Keep a trailing FA: it may be the first half of a header.
                keep_from = n - 1 if n and buf[n - 1] == 0xFA else n
                self.stats.garbage_bytes += keep_from - pos
                pos = keep_from
                break
            self.stats.garbage_bytes += start - pos
            if start + 3 > n:
                pos = start
                break
            count = buf[start + 2]
            if count < MIN_COUNT:
                self.stats.bad_count += 1
                self._note(f"impossible byte count {count}")
                self.stats.garbage_bytes += 1
                pos = start + 1
                continue
            end = start + 3 + count
            if end > n:
                pos = start
                break
            body = bytes(buf[start + 3 : end - 2])
            if checksum(body) == (buf[end - 2] << 8) | buf[end - 1]:
                out.append(Packet(body[0], body[1:], self._stamp_of(end) if self._chunks else None))
                self.stats.packets += 1
                pos = end
            else:
                self.stats.bad_checksum += 1
                self._note("bad checksum")
                self.stats.garbage_bytes += 1
                pos = start + 1
        if pos:
            self._consume(pos)
        return out
