"""The pyserial link against the simulator's robot, over TCP and over a pseudo-terminal (real serial path)."""

from __future__ import annotations

import dataclasses
import time

import pytest
import serial

from schemas.robot_model import robot_model
from services.bridge import arcos
from services.bridge.link import ArcosLink
from services.bridge.sip import parse_sip
from tests.bridge.conftest import SimRobot


def _sips(link: ArcosLink, duration_s: float) -> list:
    model = robot_model("p3dx")
    out = []
    deadline = time.monotonic() + duration_s
    while time.monotonic() < deadline:
        packets, _ = link.read_packets(0.05)
        out += [parse_sip(p.data, model) for p in packets if p.ptype in arcos.SIP_TYPES]
    return out


@pytest.mark.parametrize("transport", ["tcp", "pty"])
def test_link_handshakes_reads_config_and_sips_and_drives(sim_robot: SimRobot, transport: str) -> None:
    link = ArcosLink(sim_robot.url(transport))
    hs = link.open()
    try:
        assert (hs.name, hs.robot_class, hs.subclass) == ("MobileSim", "Pioneer", "p3dx")
        assert hs.config is not None and hs.config.watchdog_ms == 2000 and hs.config.sip_cycle_ms == 100
        assert hs.baud == (9600 if transport == "pty" else None)  # CONFIG says no autobaud: stay at 9600
        sips = _sips(link, 0.55)
        assert 4 <= len(sips) <= 7  # 10 Hz
        assert all(s.motors_enabled and s.sonar_on for s in sips)  # ENABLE 1 and SONAR 1 took effect
        assert any(s.sonar_ranges_m for s in sips)
        link.send(arcos.com_int(arcos.VEL, 200))
        link.send(arcos.com_int(arcos.RVEL, 0))
        moving = _sips(link, 1.2)
        assert moving[-1].v_mps == pytest.approx(0.2, abs=0.02)
        assert sim_robot.true_v_mps == pytest.approx(0.2, abs=1e-6)
        assert link.parser.stats.dropped == 0
    finally:
        link.close()
    # The clean close (ENABLE 0, CLOSE) ended the session: the robot stops and the port takes a new client.
    time.sleep(0.6)
    assert sim_robot.true_v_mps < 0.2
    again = ArcosLink(sim_robot.url(transport))
    again.open()
    again.close()


def test_link_reports_a_closed_tcp_connection(sim_robot: SimRobot) -> None:
    link = ArcosLink(sim_robot.tcp_url)
    link.open()
    sim_robot.stop_tcp()
    with pytest.raises(serial.SerialException, match="(?i)disconnect|closed|read failed"):
        deadline = time.monotonic() + 3.0
        while time.monotonic() < deadline:
            link.read_packets(0.05)
    link.close(clean=False)


def test_link_switches_serial_baud_with_hostbaud_when_config_allows(sim_robot: SimRobot) -> None:
    """CONFIG autobaud = 2 -> HOSTBAUD 38400 and the port's own rate changes; the link keeps working.

    The simulator's CONFIG says autobaud 0, so the test hands the link a CONFIG with autobaud 2; the
    simulator takes HOSTBAUD as a known command it has no use for (a pty has no baud rate)."""
    link = ArcosLink(sim_robot.pty.device_path, baud=9600, switch_baud=38400)
    hs = link.open()
    try:
        assert hs.baud == 9600 and link.port.baudrate == 9600
        before = sim_robot.pty.counters["unsupported_command"]
        assert hs.config is not None
        assert (
            link._switch_baud(dataclasses.replace(hs.config, autobaud=0)) == 9600
        )  # not allowed: no HOSTBAUD
        assert sim_robot.pty.counters["unsupported_command"] == before
        assert link._switch_baud(dataclasses.replace(hs.config, autobaud=2)) == 38400
        assert link.port.baudrate == 38400
        assert sim_robot.pty.counters["unsupported_command"] == before + 1  # the HOSTBAUD
        assert len(_sips(link, 0.35)) >= 2
    finally:
        link.close()
