"""The bridge's sans-IO ARCOS link against the simulator's robot session on the sim clock: no I/O, no threads.

Every time below is sim time; the driver steps the world 20 ms at a time (the bridge's control period).
"""

from __future__ import annotations

import pytest

from schemas.robot_model import robot_model
from services.bridge import arcos
from services.bridge.actions import (
    Close,
    Connected,
    ConnectFailed,
    Handshake,
    Lost,
    Note,
    Open,
    Packets,
    SetBaud,
)
from services.bridge.link import ArcosLink
from services.bridge.sip import parse_config, parse_sip
from sim.simulation import Simulation
from tests.bridge.sim_driver import SimDriver

TCP = "socket://127.0.0.1:8101"
TTY = "/dev/ttyUSB0"
P3DX = robot_model("p3dx")
SYNC = {0: "SYNC0", 1: "SYNC1", 2: "SYNC2"}


def _driver(url: str = TCP, left_open: bool = False, **kwargs) -> SimDriver:
    link = ArcosLink(url, serial="://" not in url, backoff_initial_s=0.5, backoff_max_s=5.0)
    d = SimDriver(Simulation("paper", seed=1), link, **kwargs)
    if left_open:
        d.open_robot_elsewhere()
    d.apply(link.poll(d.now_ns()))  # as the adapter does when it starts
    return d


def _connect(d: SimDriver, max_s: float = 5.0) -> Handshake:
    d.run_until(lambda: d.link.connected, max_s)
    return d.actions(Connected)[-1][1].handshake


def _names(sent: list[tuple[float, int, bytes]]) -> list[str]:
    """Written packets by name: SYNC0..2 have no argument (PULSE is SYNC0's packet: after OPEN it is PULSE);
    the rest are `NAME arg`."""
    names = {v: k for k, v in vars(arcos).items() if k.isupper() and isinstance(v, int) and k != "PULSE"}
    out: list[str] = []
    for _, ptype, data in sent:
        if not data:
            out.append("PULSE" if ptype == 0 and "OPEN 1" in out else SYNC.get(ptype, str(ptype)))
        else:
            out.append(f"{names.get(ptype, ptype)} {arcos.decode_int_arg(data)}")
    return out


def _sips(d: SimDriver, since_s: float) -> list:
    return [
        parse_sip(p.data, P3DX)
        for _, a in d.actions(Packets, since_s)
        for p in a.packets
        if p.ptype in arcos.SIP_TYPES
    ]


class ConfigRewriter:
    """Rewrites the robot's CONFIG packets (a robot whose firmware says autobaud 2, or one with no CONFIG)."""

    def __init__(self, autobaud: int | None = None, drop: bool = False) -> None:
        self.autobaud, self.drop = autobaud, drop
        self.parser = arcos.PacketParser()

    def __call__(self, data: bytes) -> bytes:
        out = b""
        for p in self.parser.feed(data):
            if p.ptype == arcos.CONFIG_TYPE:
                if self.drop:
                    continue
                body = bytearray(p.data)
                body[-31] = self.autobaud  # the autobaud byte of the simulator's CONFIG
                assert parse_config(bytes(body)).autobaud == self.autobaud
                p = arcos.Packet(p.ptype, bytes(body))
            out += p.encode()
        return out


# ---------------------------------------------------------------------------------------------- connect


@pytest.mark.parametrize("chunk", [0, 1], ids=["whole", "byte-by-byte"])
def test_link_handshakes_reads_config_and_hands_on_sips(chunk: int) -> None:
    d = _driver(chunk=chunk)
    hs = _connect(d)
    assert (hs.name, hs.robot_class, hs.subclass, hs.baud) == ("MobileSim", "Pioneer", "p3dx", None)
    assert hs.config is not None and hs.config.watchdog_ms == 2000 and hs.config.sip_cycle_ms == 100
    names = _names(d.sent)
    assert names == ["SYNC0", "SYNC1", "SYNC2", "OPEN 1", "CONFIG 1", "ENABLE 1", "SONAR 1"]
    t_sync2 = d.sent[2][0]
    t_open = d.sent[3][0]
    assert t_open - t_sync2 == pytest.approx(0.1, abs=0.021)  # one 100 ms cycle before OPEN
    assert d.actions(Open)[0][0] == 0.0 and len(d.actions(Open)) == 1

    t = d.t_s
    d.run(1.0)
    sips = _sips(d, t)
    assert 9 <= len(sips) <= 11  # 10 Hz
    assert all(s.motors_enabled and s.sonar_on for s in sips)  # ENABLE 1 and SONAR 1 took effect
    for t_s, a in d.actions(Packets, t):  # stamped with the receipt time the driver gave
        assert a.received_ns == round(1.7e18 + t_s * 1e9)
        assert all(p.stamp_ns == a.received_ns for p in a.packets)
        assert a.drops == []

    d.apply(d.link.send([arcos.com_int(arcos.VEL, 200), arcos.com_int(arcos.RVEL, 0)]))
    d.run(1.5)
    assert d.sim.robot("r1").v_mps == pytest.approx(0.2, abs=1e-6)
    assert _sips(d, d.t_s - 0.2)[-1].v_mps == pytest.approx(0.2, abs=0.02)


def test_link_goes_on_without_config_after_config_timeout() -> None:
    d = _driver(robot_filter=ConfigRewriter(drop=True))
    hs = _connect(d)
    assert hs.config is None
    configs = [
        t for t, name in zip([s[0] for s in d.sent], _names(d.sent), strict=True) if name == "CONFIG 1"
    ]
    assert len(configs) == 5  # every 200 ms for 1 s
    assert [round(b - a, 3) for a, b in zip(configs, configs[1:], strict=False)] == [0.2, 0.2, 0.2, 0.2]
    (t_connected, _) = d.actions(Connected)[0]
    assert t_connected - configs[0] == pytest.approx(1.0, abs=0.021)
    assert any("no CONFIG packet within 1.0 s" in a.text for _, a in d.actions(Note))


def test_link_closes_a_robot_left_open_and_starts_over() -> None:
    d = _driver(left_open=True)
    hs = _connect(d)
    assert hs.name == "MobileSim"
    names = _names(d.sent)
    assert names[:3] == ["SYNC0", "CLOSE 1", "SYNC0"]
    assert names[3:] == ["SYNC1", "SYNC2", "OPEN 1", "CONFIG 1", "ENABLE 1", "SONAR 1"]
    t_close, t_sync = d.sent[1][0], d.sent[2][0]
    assert t_sync - t_close == pytest.approx(0.2, abs=0.021)  # CLOSE, 0.2 s, then over again
    assert d.sim.robot("r1").open_links == 1 and d.actions(ConnectFailed) == []


def test_link_to_a_robot_that_never_answers_fails_after_ten_missed_syncs() -> None:
    d = _driver(mute=True)
    took_s = d.run_until(lambda: d.actions(ConnectFailed), 15.0)
    assert took_s == pytest.approx(10.0, abs=0.021)
    (_, failed) = d.actions(ConnectFailed)[0]
    assert failed.reason == f"{TCP}: no handshake after 10 missed replies (10.0 s)"
    syncs = [t for t, ptype, data in d.sent if ptype == 0 and not data]
    assert len(syncs) == 10 and [round(b - a, 3) for a, b in zip(syncs, syncs[1:], strict=False)] == [1.0] * 9
    assert [type(a) for _, a in d.log[-2:]] == [ConnectFailed, Close]
    t_fail = d.t_s
    d.run_until(lambda: d.actions(Open, t_fail), 1.0)
    assert d.actions(Open, t_fail)[0][0] - t_fail == pytest.approx(0.5, abs=0.021)  # then it tries again


def test_link_rejects_a_bad_sync2_reply() -> None:
    link = ArcosLink(TCP, serial=False)
    (open_,) = link.poll(0)
    assert isinstance(open_, Open)
    link.opened(0)
    link.feed(arcos.encode_packet(0) + arcos.encode_packet(1), 1_000)
    out = link.feed(arcos.encode_packet(2, b"only a name"), 2_000)
    assert [type(a) for a in out] == [ConnectFailed, Close]
    assert "bad SYNC2 reply" in out[0].reason and link.state == "waiting"


def test_link_restarts_the_sync_sequence_on_a_reply_out_of_turn() -> None:
    link = ArcosLink(TCP, serial=False)
    link.poll(0)
    link.opened(0)
    out = link.feed(
        arcos.encode_packet(0) + arcos.encode_packet(2, b"A\0B\0C\0"), 1_000
    )  # SYNC2's out of turn
    written = [arcos.PacketParser().feed(a.data)[0].ptype for a in out]
    assert written == [1, 0]  # SYNC1 after SYNC0's reply, then SYNC0 again


# ---------------------------------------------------------------------------------------------- serial


def test_link_on_a_serial_device_switches_baud_when_config_says_autobaud() -> None:
    d = _driver(TTY, robot_filter=ConfigRewriter(autobaud=2))
    hs = _connect(d)
    assert hs.baud == 38400
    names = _names(d.sent)
    assert names == [
        "SYNC0",
        "SYNC1",
        "SYNC2",
        "OPEN 1",
        "CONFIG 1",
        "HOSTBAUD 2",
        "PULSE",
        "ENABLE 1",
        "SONAR 1",
    ]
    ((t_baud, baud),) = d.actions(SetBaud)
    assert baud.baud == 38400
    t_hostbaud = d.sent[5][0]
    assert t_baud - t_hostbaud == pytest.approx(0.06, abs=0.011)  # 50 ms, on the 20 ms grid
    assert d.sent[6][0] == t_baud  # PULSE at the new rate


def test_link_on_a_serial_device_goes_back_when_nothing_comes_at_the_new_rate() -> None:
    rewrite = ConfigRewriter(autobaud=2)
    d = _driver(TTY)
    d.robot_filter = lambda data: b"" if d.actions(SetBaud) else rewrite(data)  # deaf at the new rate
    hs = _connect(d)
    assert hs.baud == 9600
    (t1, to_new), (t2, back) = d.actions(SetBaud)
    assert (to_new.baud, back.baud) == (38400, 9600)
    assert t2 - t1 == pytest.approx(1.0, abs=0.021)
    assert any("no packet at 38400 baud; back to 9600" in a.text for _, a in d.actions(Note))


def test_link_on_a_serial_device_stays_when_config_does_not_say_autobaud() -> None:
    d = _driver(TTY)
    hs = _connect(d)
    assert hs.baud == 9600 and d.actions(SetBaud) == [] and "HOSTBAUD 2" not in _names(d.sent)


# ---------------------------------------------------------------------------------------------- losing it


def test_dropped_link_closes_cleanly_then_reconnects_after_backoff() -> None:
    d = _driver()
    _connect(d)
    d.run(0.5)
    robot = d.sim.robot("r1")
    assert robot.open_links == 1 and robot.motors_enabled
    t = d.t_s
    d.apply(d.link.drop("no SIP for 2.0 s", d.now_ns()))
    assert isinstance(d.log[-2][1], Lost) and d.log[-2][1].reason == "no SIP for 2.0 s"
    assert not d.link.connected
    assert not robot.motors_enabled  # ENABLE 0 went out at once
    d.run(0.25)
    after = [
        (round(s - t, 3), name)
        for (s, _, _), name in zip(d.sent_since(t), _names(d.sent_since(t)), strict=True)
    ]
    assert after[:2] == [(0.0, "ENABLE 0"), (0.1, "CLOSE 1")]
    assert robot.open_links == 0  # CLOSE ended the session
    ((t_close, _),) = d.actions(Close, t)
    assert round(t_close - t, 3) == 0.2
    assert d.actions(Packets, t) == []  # nothing is handed on once dropped
    d.run_until(lambda: d.actions(Connected, t), 3.0)
    ((t_open, _),) = d.actions(Open, t)
    assert round(t_open - t_close, 3) == 0.5
    d.run(0.5)
    assert _sips(d, d.t_s - 0.4) and robot.open_links == 1


def test_broken_stream_is_lost_without_a_clean_close_and_reconnects() -> None:
    d = _driver()
    _connect(d)
    d.run(0.3)
    t = d.t_s
    d.cut()  # the robot's end goes away
    d.apply(d.link.stream_failed("connection closed by the robot", d.now_ns()))
    assert [type(a) for _, a in d.log[-2:]] == [Close, Lost]
    d.run_until(lambda: d.actions(Connected, t), 3.0)
    assert _names(d.sent_since(t))[0] == "SYNC0"  # no ENABLE 0 / CLOSE on a broken stream
    assert d.actions(Open, t)[0][0] - t == pytest.approx(0.5, abs=0.021)


def test_backoff_doubles_while_attempts_fail_and_restarts_after_a_connection() -> None:
    d = _driver(open_error="cannot open socket://127.0.0.1:8101: [Errno 111] Connection refused")
    d.run(30.0)
    opens = [t for t, _ in d.actions(Open)]
    gaps = [round(b - a, 3) for a, b in zip(opens, opens[1:], strict=False)]
    assert gaps[:7] == [0.5, 1.0, 2.0, 4.0, 5.0, 5.0, 5.0]
    assert len(d.actions(ConnectFailed)) == len(opens)
    assert d.actions(ConnectFailed)[0][1].reason.startswith("cannot open socket://")

    d.open_error = None
    d.run_until(lambda: d.link.connected, 8.0)
    d.cut()
    d.open_error = "cannot open: refused again"
    t = d.t_s
    d.apply(d.link.stream_failed("connection closed by the robot", d.now_ns()))
    d.run(4.5)
    opens = [t] + [s for s, _ in d.actions(Open, t)]
    assert [round(b - a, 3) for a, b in zip(opens, opens[1:], strict=False)] == [0.5, 0.5, 1.0, 2.0]


def test_failed_handshake_write_counts_as_a_failed_attempt() -> None:
    link = ArcosLink(TCP, serial=False)
    link.poll(0)
    link.opened(0)
    out = link.stream_failed("write failed: [Errno 32] Broken pipe", 5)
    assert [type(a) for a in out] == [Close, ConnectFailed]
    assert out[1].reason == f"{TCP}: link failed during handshake: write failed: [Errno 32] Broken pipe"
    assert link.poll(5 + 499_999_999) == [] and isinstance(link.poll(5 + 500_000_000)[0], Open)


# ---------------------------------------------------------------------------------------------- stopping


def test_stop_closes_cleanly_and_does_not_reconnect() -> None:
    d = _driver()
    _connect(d)
    d.run(0.3)
    t = d.t_s
    d.apply(d.link.stop(d.now_ns()))
    d.run(2.0)
    assert d.link.stopped
    assert _names(d.sent_since(t)) == ["ENABLE 0", "CLOSE 1"]
    assert [round(s - t, 3) for s, _, _ in d.sent_since(t)] == [0.0, 0.1]
    assert [round(s - t, 3) for s, _ in d.actions(Close, t)] == [0.2]
    assert d.actions(Open, t) == [] and d.actions(Lost, t) == []  # a stop is not a fault
    assert d.sim.robot("r1").open_links == 0


def test_finish_sends_what_is_left_of_the_clean_close_at_once() -> None:
    d = _driver()
    _connect(d)
    n = len(d.sent)
    d.apply(d.link.finish(d.now_ns()))
    assert d.link.stopped
    assert _names(d.sent[n:]) == ["ENABLE 0", "CLOSE 1"] and isinstance(d.log[-1][1], Close)
    assert d.sim.robot("r1").open_links == 0


def test_stop_while_waiting_to_reconnect_stops_at_once() -> None:
    d = _driver(open_error="cannot open: refused")
    d.run(0.1)
    assert d.link.stop(d.now_ns()) == [] and d.link.stopped
    d.run(2.0)
    assert len(d.actions(Open)) == 1
