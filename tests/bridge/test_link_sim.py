"""The link over real streams to the simulator's robot: TCP and a pseudo-terminal (the real serial path),
through the runtime's `SerialStream`, on the wall clock."""

from __future__ import annotations

import re

import pytest

from schemas.robot_model import robot_model
from services.bridge import arcos
from services.bridge.actions import Close, Connected, Lost, Packets
from services.bridge.link import ArcosLink
from services.bridge.sip import parse_config, parse_sip
from services.runtime.devices import is_serial_device
from sim.arcos_server import ArcosSession
from tests.bridge.conftest import SimRobot
from tests.bridge.stream_driver import StreamDriver

P3DX = robot_model("p3dx")


def _link(url: str, **kwargs) -> ArcosLink:
    return ArcosLink(url, serial=is_serial_device(url), **kwargs)


def _connect(d: StreamDriver) -> Connected:
    d.perform(d.link.poll(d.clock.now_ns()))
    d.run_until(lambda: d.link.connected, 5.0)
    return d.of(Connected)[-1]


def _sips(d: StreamDriver, since: int) -> list:
    return [
        parse_sip(p.data, P3DX)
        for a in d.of(Packets)[since:]
        for p in a.packets
        if p.ptype in arcos.SIP_TYPES
    ]


@pytest.mark.parametrize("transport", ["tcp", "pty"])
def test_link_handshakes_reads_config_and_sips_and_drives(sim_robot: SimRobot, transport: str) -> None:
    d = StreamDriver(_link(sim_robot.url(transport)))
    hs = _connect(d).handshake
    assert (hs.name, hs.robot_class, hs.subclass) == ("MobileSim", "Pioneer", "p3dx")
    assert hs.config is not None and hs.config.watchdog_ms == 2000 and hs.config.sip_cycle_ms == 100
    assert hs.baud == (9600 if transport == "pty" else None)  # CONFIG says no autobaud: stay at 9600
    n = len(d.of(Packets))
    d.run(0.55)
    sips = _sips(d, n)
    assert 4 <= len(sips) <= 7  # 10 Hz
    assert all(s.motors_enabled and s.sonar_on for s in sips)  # ENABLE 1 and SONAR 1 took effect
    assert any(s.sonar_ranges_m for s in sips)
    d.perform(d.link.send([arcos.com_int(arcos.VEL, 200), arcos.com_int(arcos.RVEL, 0)]))
    n = len(d.of(Packets))
    d.run(1.2)
    assert _sips(d, n)[-1].v_mps == pytest.approx(0.2, abs=0.02)
    assert sim_robot.true_v_mps == pytest.approx(0.2, abs=1e-6)
    assert d.link.parser.stats.dropped == 0

    # The clean close (ENABLE 0, CLOSE) ends the session: the robot stops and the port takes a new client.
    d.perform(d.link.stop(d.clock.now_ns()))
    d.run_until(lambda: d.link.stopped, 1.0)
    assert d.stream is None and isinstance(d.log[-1], Close)
    d.run(0.6)
    assert sim_robot.true_v_mps < 0.2 and sim_robot.sim.robot("r1").open_links == 0
    again = StreamDriver(_link(sim_robot.url(transport)))
    _connect(again)
    again.perform(again.link.finish(again.clock.now_ns()))


def test_link_reports_a_closed_tcp_connection_and_reconnects(sim_robot: SimRobot) -> None:
    d = StreamDriver(_link(sim_robot.tcp_url, backoff_initial_s=0.2))
    _connect(d)
    port = sim_robot.stop_tcp()
    d.run_until(lambda: d.of(Lost), 3.0)
    assert re.search("(?i)disconnect|closed|read failed", d.of(Lost)[0].reason)
    sim_robot.start_tcp(port)
    d.run_until(lambda: len(d.of(Connected)) == 2, 5.0)
    d.perform(d.link.finish(d.clock.now_ns()))


def _autobaud_config(original):
    """`ArcosSession._config` with the autobaud byte set to 2 (the simulator's CONFIG says 0)."""

    def config(self: ArcosSession) -> bytes:
        packet = original(self)
        body = bytearray(packet[4:-2])
        body[-31] = 2
        assert parse_config(bytes(body)).autobaud == 2
        return arcos.encode_packet(arcos.CONFIG_TYPE, bytes(body))

    return config


def test_link_switches_serial_baud_with_hostbaud_when_config_allows(sim_robot: SimRobot, monkeypatch) -> None:
    """CONFIG autobaud = 2 -> HOSTBAUD 38400 and the port's own rate changes; the link keeps working.

    The simulator takes HOSTBAUD as a known command it has no use for (a pty has no baud rate)."""
    monkeypatch.setattr(ArcosSession, "_config", _autobaud_config(ArcosSession._config))
    before = sim_robot.pty.counters["unsupported_command"]
    d = StreamDriver(_link(sim_robot.pty.device_path, baud=9600, switch_baud=38400))
    hs = _connect(d).handshake
    try:
        assert hs.config is not None and hs.config.autobaud == 2
        assert hs.baud == 38400
        assert d.stream is not None and d.stream._port.baudrate == 38400
        assert sim_robot.pty.counters["unsupported_command"] == before + 1  # the HOSTBAUD
        n = len(d.of(Packets))
        d.run(0.35)
        assert len(_sips(d, n)) >= 2
    finally:
        d.perform(d.link.finish(d.clock.now_ns()))
