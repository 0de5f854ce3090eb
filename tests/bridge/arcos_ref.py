"""An independent reference encoder for the tests, written from shared/reference/arcos-protocol.md.

Framing and checksum are the simulator tests' reference client's (also independent of `sim` and `services`)."""

from __future__ import annotations

import struct

from tests.sim.arcos_client import pkt

ref_packet = pkt  # §1 framing: FA FB count type data ck_hi ck_lo


def ref_sip(
    x: int = 0,
    y: int = 0,
    th: int = 0,
    lvel: int = 0,
    rvel: int = 0,
    battery_dv: int = 120,
    stall_bumpers: int = 0,
    flags: int = 1,
    sonars: dict[int, int] | None = None,
    rotvel_tenth_deg: int | None = None,
    battery_x10: int | None = None,
    ptype: int = 0x32,
) -> bytes:
    """A standard SIP packet (§5 field table), fields 1-11 plus the sonar list and optional tail."""
    sonars = sonars or {}
    data = struct.pack(
        "<HHhhhBHhHBB",
        x & 0xFFFF,
        y & 0xFFFF,
        th,
        lvel,
        rvel,
        battery_dv,
        stall_bumpers,
        0,
        flags,
        0,
        len(sonars),
    )
    for number, value in sonars.items():
        data += struct.pack("<BH", number, value)
    if rotvel_tenth_deg is not None or battery_x10 is not None:
        data += bytes((0, 0, 0, 0xFF, 0xFF))  # gripstate anport analog digin digout
        data += struct.pack("<H", battery_x10 if battery_x10 is not None else battery_dv)
        data += bytes((0,))  # chargestate
        data += struct.pack("<h", rotvel_tenth_deg or 0)
    return ref_packet(ptype, data)
