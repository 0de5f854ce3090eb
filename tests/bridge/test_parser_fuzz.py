"""Property tests of the stream parser and SIP decoder on thousands of random and corrupted streams."""

from __future__ import annotations

import math
import random

import pytest

from schemas.messages import Odometry, Sonar
from schemas.robot_model import robot_model
from services.bridge import arcos, core
from services.bridge.sip import SipError, parse_sip
from tests.bridge.arcos_ref import ref_packet, ref_sip
from tests.sim.arcos_client import ref_checksum

N_STREAMS = 3000


def _random_packet(rng: random.Random) -> bytes:
    return ref_packet(rng.randrange(256), rng.randbytes(rng.randrange(0, 80)))


def _garbage(rng: random.Random) -> bytes:
    g = bytearray(rng.randbytes(rng.randrange(0, 40)))
    for _ in range(rng.randrange(0, 3)):  # sprinkle fake headers, the parser's hardest case
        g[rng.randrange(len(g) + 1) : 0] = b"\xfa\xfb" + bytes((rng.randrange(256),))
    return bytes(g)


def _corrupt(rng: random.Random, packet: bytes) -> bytes:
    """One byte changed anywhere after the count byte: a checksum can always catch this."""
    buf = bytearray(packet)
    i = rng.randrange(3, len(buf))
    buf[i] ^= rng.randrange(1, 256)
    return bytes(buf)


def _stream(rng: random.Random) -> tuple[bytes, list[bytes]]:
    """A stream of valid packets mixed with garbage, corrupted and truncated packets; and the valid ones."""
    parts: list[bytes] = []
    valid: list[bytes] = []
    for _ in range(rng.randrange(1, 12)):
        kind = rng.random()
        if kind < 0.45:
            p = _random_packet(rng)
            parts.append(p)
            valid.append(p)
        elif kind < 0.65:
            parts.append(_garbage(rng))
        elif kind < 0.85:
            parts.append(_corrupt(rng, _random_packet(rng)))
        else:
            p = _random_packet(rng)
            parts.append(p[: rng.randrange(1, len(p))])
    return b"".join(parts), valid


def _feed_in_chunks(rng: random.Random, parser: arcos.PacketParser, stream: bytes) -> list[arcos.Packet]:
    """Feed in random chunks 1 ms apart, then let the line go quiet (so a partial packet expires)."""
    out: list[arcos.Packet] = []
    i = 0
    while i < len(stream):
        n = rng.randrange(1, 64)
        out += parser.feed(stream[i : i + n], stamp_ns=i * 1_000_000)
        i += n
    out += parser.feed(b"", stamp_ns=(i + 200) * 1_000_000)
    assert parser.pending() == 0
    return out


def _is_subsequence(needles: list[bytes], hay: list[bytes]) -> bool:
    it = iter(hay)
    return all(any(n == h for h in it) for n in needles)


def test_parser_recovers_every_valid_packet_from_corrupted_streams() -> None:
    streams_with_accidents = 0
    total_valid = 0
    for seed in range(N_STREAMS):
        rng = random.Random(seed)
        stream, valid = _stream(rng)
        parser = arcos.PacketParser()
        got = [p.encode() for p in _feed_in_chunks(rng, parser, stream)]
        total_valid += len(valid)
        for p in got:  # whatever comes out is a well-formed packet by the reference's rules
            assert p[:2] == b"\xfa\xfb" and p[2] == len(p) - 3
            assert ref_checksum(p[3:-2]) == (p[-2] << 8) | p[-1]
        accidental = [p for p in got if p not in valid]
        if accidental:
            # Random bytes after a fake header can pass a 16-bit checksum (about 1 in 65536).
            streams_with_accidents += 1
            continue
        assert _is_subsequence(valid, got), f"seed {seed}: a valid packet was lost"
        assert len(got) == len(valid), f"seed {seed}"
    assert total_valid > 4000
    assert streams_with_accidents <= N_STREAMS // 200


def test_parser_never_crashes_on_pure_random_bytes() -> None:
    for seed in range(N_STREAMS):
        rng = random.Random(10_000 + seed)
        parser = arcos.PacketParser()
        data = rng.randbytes(rng.randrange(0, 300))
        for p in _feed_in_chunks(rng, parser, data):
            assert ref_checksum(bytes((p.ptype,)) + p.data) == ref_checksum(p.encode()[3:-2])
        assert parser.pending() <= 258


def test_parser_counts_bad_checksums_and_resynchronizes_at_next_header() -> None:
    good = ref_sip(x=10, y=20)
    bad = bytearray(good)
    bad[6] ^= 0x55
    parser = arcos.PacketParser()
    packets = parser.feed(b"\x00\x13" + bytes(bad) + b"junk" + good)
    assert [p.encode() for p in packets] == [good]
    assert parser.stats.bad_checksum == 1
    assert parser.take_drops() == ["bad checksum"]
    assert parser.take_drops() == []


def test_parser_drops_stale_partial_packet_after_gap() -> None:
    good = ref_sip(x=1)
    parser = arcos.PacketParser()
    # A truncated packet claiming 200 bytes, then silence, then a good SIP: the SIP is not held back.
    assert parser.feed(b"\xfa\xfb\xc8\x32\x01\x02", stamp_ns=0) == []
    packets = parser.feed(good, stamp_ns=150_000_000)
    assert [p.encode() for p in packets] == [good]
    assert parser.stats.stale_partial == 1


def test_packets_held_behind_a_fake_header_keep_their_own_receipt_stamps() -> None:
    sips = [ref_sip(x=i) for i in range(4)]
    parser = arcos.PacketParser()
    out = parser.feed(b"\xfa\xfb\x90" + sips[0], stamp_ns=1000)  # a fake header claiming 144 bytes
    out += parser.feed(sips[1], stamp_ns=1050)
    out += parser.feed(sips[2], stamp_ns=1090)
    out += parser.feed(sips[3] + bytes(100), stamp_ns=1120)  # now the fake packet is complete: bad checksum
    assert [p.encode() for p in out] == sips
    assert [p.stamp_ns for p in out] == [1000, 1050, 1090, 1120]


def test_parser_handles_packet_split_at_every_byte() -> None:
    good = ref_sip(x=5, sonars={0: 1000, 3: 250})
    for cut in range(len(good) + 1):
        parser = arcos.PacketParser()
        out = parser.feed(good[:cut]) + parser.feed(good[cut:])
        assert [p.encode() for p in out] == [good]


def _assert_reading_well_formed(sip_data: bytes) -> bool:
    model = robot_model("p3dx")
    try:
        sip = parse_sip(sip_data, model)
    except SipError:
        return False
    pose = core.OdometryIntegrator(model).update(sip)
    odom = core.odometry_message("r1", 1, pose, sip)
    Odometry.decode(odom.encode())  # survives the bus's own validation
    for value in (odom.x_m, odom.y_m, odom.theta_rad, odom.v_mps, odom.omega_radps, odom.battery_v):
        assert math.isfinite(value)
    assert -math.pi <= odom.theta_rad < math.pi
    sonar = core.sonar_message("r1", 1, sip, model.sonar_max_range_m)
    if sonar is not None:
        Sonar.decode(sonar.encode())
        assert set(sonar.ranges_m) <= {s.index for s in model.sonars}
        assert all(0 <= r <= 65535 * model.range_conv_mm_per_unit / 1000 for r in sonar.ranges_m.values())
    return True


def test_sip_decoder_never_produces_a_malformed_reading_from_random_data() -> None:
    accepted = 0
    for seed in range(N_STREAMS):
        rng = random.Random(20_000 + seed)
        data = bytearray(rng.randbytes(rng.randrange(0, 120)))
        if len(data) > 18 and rng.random() < 0.7:
            data[18] = rng.randrange(0, 8)  # a plausible sonar count, so many get past the length check
            for k in range(data[18]):
                if 19 + 3 * k < len(data) and rng.random() < 0.8:
                    data[19 + 3 * k] = rng.randrange(0, 16)
        accepted += _assert_reading_well_formed(bytes(data))
    assert accepted > 100  # the property was exercised on accepted SIPs, not only on rejections


@pytest.mark.parametrize(
    ("data", "why"),
    [
        (b"\x00" * 18, "shorter"),
        (ref_sip(sonars={0: 100})[4:-2][:-1], "room"),  # sonar list cut short
        (ref_sip(sonars={16: 100})[4:-2], "not one of"),  # p3dx has sonars 0-15
    ],
)
def test_sip_decoder_rejects_malformed_sips(data: bytes, why: str) -> None:
    with pytest.raises(SipError, match=why):
        parse_sip(data, robot_model("p3dx"))
