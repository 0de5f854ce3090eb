"""The bridge service as a real process on a real router, driving the simulator's robot."""

from __future__ import annotations

import threading
import time

import pytest

from schemas.messages import EStop, Event, EventKind, Odometry, Sonar, VelocityCommand
from services.runtime import Bus
from tests.bridge.conftest import ROBOT, SimRobot
from tests.support import wait_for


class Collector:
    """Messages received on zenoh's thread, with their receipt time."""

    def __init__(self) -> None:
        self.items: list[tuple[float, object]] = []
        self.lock = threading.Lock()

    def __call__(self, msg: object, _key: str) -> None:
        with self.lock:
            self.items.append((time.monotonic(), msg))

    def since(self, t: float) -> list:
        with self.lock:
            return [m for (ts, m) in self.items if ts >= t]

    def events(self, kind: EventKind, since: float = 0.0) -> list[Event]:
        return [e for e in self.since(since) if e.kind == kind]


def _listen(bus: Bus) -> tuple[Collector, Collector, Collector]:
    odom, sonar, events = Collector(), Collector(), Collector()
    bus.subscribe(bus.keys.odom(ROBOT), Odometry, odom)
    bus.subscribe(bus.keys.sonar(ROBOT), Sonar, sonar)
    bus.subscribe(bus.keys.event("*"), Event, events)
    return odom, sonar, events


def _drive(bus: Bus, v_mps: float, duration_s: float, robot_id: str = ROBOT) -> float:
    """Publish cmd_vel at 20 Hz for `duration_s`; returns the monotonic time of the last publish."""
    end = time.monotonic() + duration_s
    last = time.monotonic()
    while time.monotonic() < end:
        cmd = VelocityCommand(stamp_ns=time.time_ns(), robot_id=robot_id, v_mps=v_mps, omega_radps=0.0)
        bus.put(bus.keys.cmd_vel(ROBOT), cmd, kind="command")
        last = time.monotonic()
        time.sleep(0.05)
    return last


def _start_bridge(start_service, url: str):
    return start_service("bridge", ROBOT, config={"port": url, "model": "p3dx", "backoff_max_s": 1.0})


@pytest.mark.parametrize("transport", ["tcp", "pty"])
def test_bridge_publishes_odometry_and_sonar_and_stops_robot_when_commands_stop(
    bus: Bus, start_service, sim_robot: SimRobot, transport: str
) -> None:
    odom, sonar, events = _listen(bus)
    _start_bridge(start_service, sim_robot.url(transport))
    wait_for(lambda: events.events(EventKind.ROBOT_OK), 10.0, "ROBOT_OK")
    t0_ns = time.time_ns()
    wait_for(lambda: len(odom.since(0)) >= 5 and sonar.since(0), 5.0, "odometry and sonar")
    latest: Odometry = odom.since(0)[-1]
    assert latest.robot_id == ROBOT and latest.motors_enabled
    assert abs(latest.stamp_ns - t0_ns) < 2e9  # stamped at receipt, on this machine's clock
    scan: Sonar = sonar.since(0)[-1]
    assert set(scan.ranges_m) <= set(range(16)) and scan.max_range_m == pytest.approx(4.335)

    _drive(bus, 0.3, 1.6)
    assert sim_robot.true_v_mps == pytest.approx(0.3, abs=1e-6)
    assert odom.since(0)[-1].v_mps == pytest.approx(0.3, abs=0.03)
    last_cmd = _drive(bus, 0.3, 0.2)
    while sim_robot.true_v_mps != 0.0 and time.monotonic() - last_cmd < 2.0:
        time.sleep(0.002)
    stopped_after_s = time.monotonic() - last_cmd
    assert stopped_after_s <= 0.6, (
        f"true velocity reached zero {stopped_after_s:.3f} s after the last command"
    )
    assert stopped_after_s >= 0.4  # the last command was held for the timeout, not dropped early
    wait_for(lambda: odom.since(0)[-1].v_mps == 0.0, 1.0, "odometry to report the stop")
    print(f"{transport}: true velocity zero {stopped_after_s * 1000:.0f} ms after the last command")


def test_bridge_estop_latches_over_commands_until_cleared(
    bus: Bus, start_service, sim_robot: SimRobot
) -> None:
    odom, _, events = _listen(bus)
    bridge = _start_bridge(start_service, sim_robot.tcp_url)
    wait_for(lambda: events.events(EventKind.ROBOT_OK), 10.0, "ROBOT_OK")
    _drive(bus, 0.25, 1.2)
    assert sim_robot.true_v_mps == pytest.approx(0.25, abs=1e-6)

    t = time.monotonic()
    bus.put(bus.keys.estop("*"), EStop(stamp_ns=time.time_ns(), engaged=True, source="test"), kind="command")
    wait_for(lambda: sim_robot.true_v_mps == 0.0, 0.3, "the e-stop to stop the robot")
    _drive(bus, 0.25, 0.8)  # commands during the e-stop are ignored
    assert sim_robot.true_v_mps == 0.0
    (estop_event,) = events.events(EventKind.ESTOP, since=t)
    assert estop_event.severity == "alarm" and estop_event.robot_id == ROBOT

    bus.put(
        bus.keys.estop(ROBOT),
        EStop(stamp_ns=time.time_ns(), robot_id=ROBOT, engaged=False, source="test"),
        kind="command",
    )
    _drive(bus, 0.25, 0.8, robot_id="r2")  # a command naming another robot does not drive this one
    assert sim_robot.true_v_mps == 0.0
    _drive(bus, 0.25, 1.2)
    assert sim_robot.true_v_mps == pytest.approx(0.25, abs=1e-6)

    # A clean stop: ENABLE 0 then CLOSE, so the robot's motors are off and its session is over.
    assert bridge.stop() == 0
    robot = sim_robot.sim.robot(ROBOT)
    wait_for(lambda: robot.open_links == 0, 2.0, "the robot's session to close")
    assert not robot.motors_enabled
    assert sim_robot.tcp.counters.get("unknown_command", 0) == 0


def test_bridge_link_loss_faults_stops_publishing_and_resumes(
    bus: Bus, start_service, sim_robot: SimRobot
) -> None:
    odom, _, events = _listen(bus)
    _start_bridge(start_service, sim_robot.tcp_url)
    wait_for(lambda: events.events(EventKind.ROBOT_OK), 10.0, "ROBOT_OK")
    wait_for(lambda: odom.since(0), 3.0, "odometry")

    # 1. The connection goes away.
    t_cut = time.monotonic()
    port = sim_robot.stop_tcp()
    wait_for(lambda: events.events(EventKind.ROBOT_FAULT, since=t_cut), 2.0, "ROBOT_FAULT after disconnect")
    t_fault = time.monotonic()
    before: Odometry = odom.since(0)[-1]
    time.sleep(1.5)  # the bridge retries meanwhile (connection refused)
    assert odom.since(t_fault + 0.05) == []  # nothing stale is published while the link is down
    assert len(events.events(EventKind.ROBOT_FAULT, since=t_cut)) == 1  # one fault per outage, not per retry
    sim_robot.start_tcp(port)
    wait_for(lambda: events.events(EventKind.ROBOT_OK, since=t_cut), 5.0, "ROBOT_OK after reconnect")
    wait_for(lambda: odom.since(time.monotonic() - 0.3), 2.0, "odometry after reconnect")
    after: Odometry = odom.since(0)[-1]
    assert abs(after.x_m - before.x_m) < 0.05 and abs(after.y_m - before.y_m) < 0.05  # continuous

    # 2. The link stays up but SIPs stop (no SIP for 2 s).
    t_freeze = time.monotonic()
    sim_robot.freeze()
    wait_for(lambda: events.events(EventKind.ROBOT_FAULT, since=t_freeze), 3.5, "ROBOT_FAULT after SIPs stop")
    fault_after_s = time.monotonic() - t_freeze
    assert 1.8 <= fault_after_s <= 3.0
    sim_robot.unfreeze()
    wait_for(lambda: events.events(EventKind.ROBOT_OK, since=t_freeze), 5.0, "ROBOT_OK after SIPs resume")
    wait_for(lambda: odom.since(time.monotonic() - 0.3), 2.0, "odometry after SIPs resume")


def test_bridge_survives_a_noisy_line_and_never_publishes_a_malformed_reading(
    bus: Bus, start_service, sim_robot: SimRobot
) -> None:
    from schemas.messages import Health
    from tests.bridge.noisy_line import NoisyLine

    line = NoisyLine(sim_robot.tcp.port, seed=4, rate=0.25).start()
    try:
        odom, sonar, events = _listen(bus)
        health = Collector()
        bus.subscribe(bus.keys.health("bridge", ROBOT), Health, health)
        bridge = _start_bridge(start_service, f"socket://127.0.0.1:{line.port}")
        wait_for(lambda: events.events(EventKind.ROBOT_OK), 10.0, "ROBOT_OK")
        line.noisy.set()
        t_noise = time.monotonic()
        _drive(bus, 0.2, 4.0)
        noisy = odom.since(t_noise)
        assert line.corruptions >= 5
        assert bridge.proc.poll() is None  # still running
        assert len(noisy) >= 15  # the SIPs the noise did not hit still get through
        with sim_robot.sim.lock:  # what the robot really sent: its odometry at each SIP
            sent = [(s.odom_x_m, s.odom_y_m, s.odom_theta_rad) for s in sim_robot.sim.robot(ROBOT).snapshots]
        for o in noisy:  # every published reading is one the robot sent, never one built from noise
            assert any(
                abs(o.x_m - x) < 0.001 and abs(o.y_m - y) < 0.001 and abs(o.theta_rad - th) < 0.002
                for x, y, th in sent
            ), o
            assert abs(o.v_mps) <= 0.25 and 11.0 < o.battery_v < 14.0
        assert all(b.x_m >= a.x_m for a, b in zip(noisy, noisy[1:], strict=False))  # in order
        assert all(set(s.ranges_m) <= set(range(16)) for s in sonar.since(t_noise))
        wait_for(
            lambda: (
                health.since(t_noise) and health.since(t_noise)[-1].drop_reasons.get("bad checksum", 0) > 0
            ),
            5.0,
            "bad checksums counted in health",
        )
    finally:
        line.stop()


def test_bridge_started_before_the_robot_faults_once_then_connects(
    bus: Bus, start_service, sim_robot: SimRobot, free_port
) -> None:
    odom, _, events = _listen(bus)
    port = free_port()
    _start_bridge(start_service, f"socket://127.0.0.1:{port}")
    wait_for(lambda: events.events(EventKind.ROBOT_FAULT), 5.0, "ROBOT_FAULT while nothing listens")
    time.sleep(2.0)  # several retries meanwhile
    assert len(events.events(EventKind.ROBOT_FAULT)) == 1 and odom.since(0) == []
    sim_robot.start_tcp(port)
    wait_for(lambda: events.events(EventKind.ROBOT_OK), 5.0, "ROBOT_OK once the robot is up")
    wait_for(lambda: odom.since(0), 2.0, "odometry")
