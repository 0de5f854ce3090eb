"""The bytes the bridge sends equal the reference encodings (shared/reference/arcos-protocol.md §1-4)."""

from __future__ import annotations

import pytest

from services.bridge import arcos


def reference_checksum(buf: bytes) -> int:
    """The checksum loop exactly as the reference writes it, over a whole packet buffer."""
    c, i, n = 0, 3, buf[2] - 2
    while n > 1:
        c = (c + ((buf[i] << 8) | buf[i + 1])) & 0xFFFF
        i += 2
        n -= 2
    if n == 1:
        c = c ^ buf[i]
    return c


@pytest.mark.parametrize(
    ("packet", "expected_hex"),
    [
        (arcos.com(arcos.SYNC0), "FA FB 03 00 00 00"),
        (arcos.com(arcos.SYNC1), "FA FB 03 01 00 01"),
        (arcos.com(arcos.SYNC2), "FA FB 03 02 00 02"),
        (arcos.com_int(arcos.OPEN, 1), "FA FB 06 01 3B 01 00 02 3B"),
        (arcos.com_int(arcos.CLOSE, 1), "FA FB 06 02 3B 01 00 03 3B"),
        (arcos.com_int(arcos.ENABLE, 1), "FA FB 06 04 3B 01 00 05 3B"),
        (arcos.com_int(arcos.ENABLE, 0), "FA FB 06 04 3B 00 00 04 3B"),
        (arcos.com_int(arcos.VEL, 300), "FA FB 06 0B 3B 2C 01 37 3C"),
        (arcos.com_int(arcos.VEL, -300), "FA FB 06 0B 1B 2C 01 37 1C"),
        (arcos.com_int(arcos.RVEL, 10), "FA FB 06 15 3B 0A 00 1F 3B"),
        (arcos.com_int(arcos.RVEL, -10), "FA FB 06 15 1B 0A 00 1F 1B"),
        (arcos.com(arcos.PULSE), "FA FB 03 00 00 00"),
        # VEL2: left 100 mm/s = 5 units (high byte), right -40 mm/s = -2 units (low byte, 0xFE).
        (arcos.vel2(100, -40, 20.0), "FA FB 06 20 3B FE 05 1E 40"),
        # Left -40, right 100: (-2 << 8) + 5 = -507 -> sent as 0x1B + magnitude 507.
        (arcos.vel2(-40, 100, 20.0), "FA FB 06 20 1B FB 01 1B 1C"),
    ],
)
def test_command_bytes_equal_reference_encoding(packet: bytes, expected_hex: str) -> None:
    assert packet == bytes.fromhex(expected_hex)
    assert reference_checksum(packet) == (packet[-2] << 8) | packet[-1]


def test_negative_int_argument_is_sign_byte_plus_magnitude_not_twos_complement() -> None:
    packet = arcos.com_int(arcos.RVEL, -1000)
    assert packet[4] == 0x1B
    assert packet[5:7] == (1000).to_bytes(2, "little")
    assert arcos.decode_int_arg(packet[4:7]) == -1000


def test_string_command_has_length_byte_and_trailing_nul() -> None:
    packet = arcos.com_str(15, "ab")  # SAY
    assert packet[3:][:5] == bytes((15, 0x2B, 2)) + b"ab"
    assert packet[8] == 0  # ARIA's strToBuf NUL, counted in the packet, not in the length byte
    assert packet[2] == len(packet) - 3
    assert reference_checksum(packet) == (packet[-2] << 8) | packet[-1]


def test_odd_length_body_xors_trailing_byte_into_checksum() -> None:
    body = bytes((0x20, 0x12, 0x34, 0x56))
    # words 0x2012 + 0x3456 = 0x5468, no odd byte; one more byte 0x9A XORs into the low byte.
    assert arcos.checksum(body) == 0x5468
    assert arcos.checksum(body + b"\x9a") == 0x5468 ^ 0x9A


def test_vel2_wheel_values_saturate_at_signed_byte() -> None:
    packet = arcos.vel2(10_000, -10_000, 20.0)
    value = arcos.decode_int_arg(packet[4:7]) & 0xFFFF
    assert (value >> 8) == 0x7F and (value & 0xFF) == 0x80


def test_out_of_range_arguments_are_refused() -> None:
    with pytest.raises(arcos.ArcosError):
        arcos.com_int(arcos.VEL, 70_000)
    with pytest.raises(arcos.ArcosError):
        arcos.com_str(15, "x" * 200)
