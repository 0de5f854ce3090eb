"""The simulated robot's ARCOS link, checked with an independent client (tests/sim/arcos_client.py)."""

from __future__ import annotations

import math
import socket
import struct
import time

import numpy as np
import pytest
import serial

from sim.arcos_server import ArcosPtyServer
from sim.arcos_server import LockstepLink as ServerLockstepLink
from sim.simulation import Simulation
from sim.world import OdometryError, SonarBehaviour
from tests.sim.arcos_client import (
    PacketReader,
    Unwrapper,
    cmd_int,
    cmd_vel2,
    connect_and_open,
    decode_config,
    decode_sip,
    pkt,
)
from tests.sim.conftest import box_world, corridor_world

PULSE, VEL, RVEL, CONFIG, SETO, ESTOP, STOP, ENABLE = 0, 11, 21, 18, 7, 55, 29, 4


class LockstepLink(ServerLockstepLink):
    """The server's lockstep link with the independent reader on its output."""

    def __init__(self, sim: Simulation, robot_id: str = "r1") -> None:
        super().__init__(sim, robot_id)
        self.reader = PacketReader(lambda _n: self.receive(), eof_on_empty=False)

    def sips(self) -> list:
        out = []
        while (got := self.reader.next(0.0)) is not None:
            if got[0] in (0x32, 0x33):
                out.append(decode_sip(got[1]))
        return out

    def handshake(self) -> None:
        for n in (0, 1, 2):
            self.send(pkt(n))
            assert self.reader.next(0.0)[0] == n
        self.send(cmd_int(1, 1))


def test_handshake_names_mobilesim_pioneer_p3dx_and_sips_follow_open(served_robot):
    sock, reader, sync2 = connect_and_open(served_robot.port)
    try:
        assert sync2.split(b"\0")[:3] == [b"MobileSim", b"Pioneer", b"p3dx"]
        t0 = time.monotonic()
        sips = []
        while time.monotonic() - t0 < 1.05:
            data = reader.next_of((0x32, 0x33), timeout_s=0.5)
            assert data is not None, "SIPs stopped"
            sips.append(decode_sip(data))
        assert 8 <= len(sips) <= 13, f"{len(sips)} SIPs in ~1 s, expected ~10 (100 ms cycle)"
        assert all(s.flags & 0x01 for s in sips), "motors-enabled flag"
        assert all(s.flags & 0x1E for s in sips), "sonar flags"
        assert 110 <= sips[-1].battery <= 140
        readings = {}
        for s in sips:
            readings.update(s.sonar)
        assert set(readings) == set(range(16)), "the ring (front and rear) fired within a second"
        assert all(100 <= r <= 4335 for r in readings.values())
        assert reader.bad == 0
    finally:
        sock.close()


def test_sip_reports_sonar_ranges_that_match_the_room_geometry():
    sim = Simulation(box_world(), seed=0)
    link = LockstepLink(sim)
    link.handshake()
    link.step(1.0)
    ranges: dict[int, list[int]] = {}
    for s in link.sips():
        for i, r in s.sonar.items():
            ranges.setdefault(i, []).append(r)
    # robot at (1, 2) facing +x in a 4 x 4 m room: sonar 3 and 4 (x 0.166, ±10°) see the east wall
    east_mm = (4.0 - 1.0 - 0.166) * 1000 / math.cos(math.radians(10))
    side_mm = (2.0 - 0.136) * 1000  # sonar 0 and 7 look straight left/right
    for idx, expect in ((3, east_mm), (4, east_mm), (0, side_mm), (7, side_mm)):
        median = sorted(ranges[idx])[len(ranges[idx]) // 2]
        assert abs(median - expect) < 0.08 * expect, (idx, ranges[idx], expect)


def test_vel_and_rvel_drive_the_robot_and_sips_report_it(served_robot):
    sim = served_robot.sim
    sock, reader, _ = connect_and_open(served_robot.port)
    try:
        sock.sendall(cmd_int(VEL, 300) + cmd_int(RVEL, -20))
        deadline = time.monotonic() + 3.0
        moving = None
        while time.monotonic() < deadline:
            data = reader.next_of(0x32, timeout_s=0.5)
            assert data is not None
            sip = decode_sip(data)
            if (sip.lvel + sip.rvel) / 2 > 250:
                moving = sip
                break
        assert moving is not None, "the robot never reached ~300 mm/s"
        assert moving.lvel > moving.rvel, "turning clockwise: left wheel faster"
        with sim.lock:
            pose = sim.true_pose("r1")
        assert pose[0] > sim.world.robots[0].start[0] + 0.1 and pose[2] < 0
    finally:
        sock.close()


def test_config_reply_reports_watchdog_and_motion_limits(served_robot):
    sock, reader, _ = connect_and_open(served_robot.port)
    try:
        sock.sendall(cmd_int(6, 750) + cmd_int(5, 500) + cmd_int(CONFIG, 1))
        data = reader.next_of(0x20, timeout_s=1.0)
        assert data is not None, "no CONFIG (0x20) reply"
        cfg = decode_config(data)
        assert (cfg["type"], cfg["subtype"], cfg["serial"], cfg["name"]) == (
            "Pioneer",
            "p3dx",
            "SIM",
            "MobileSim",
        )
        assert cfg["watchdog_ms"] == 2000
        assert cfg["sip_cycle"] == 100
        assert cfg["trans_vel_max"] == 750 and cfg["trans_accel"] == 500
    finally:
        sock.close()


def test_watchdog_stops_robot_when_commands_stop():
    sim = Simulation(box_world(watchdog_ms=2000), seed=0)
    link = LockstepLink(sim)
    link.handshake()
    link.send(cmd_int(VEL, 150))
    for _ in range(8):  # 4 s with a PULSE every 0.5 s: keeps driving
        link.step(0.5)
        link.send(pkt(PULSE))
    assert sim.robot("r1").v_mps == pytest.approx(0.15)
    link.step(1.9)
    assert sim.robot("r1").v_mps == pytest.approx(0.15), "stopped before the 2 s watchdog"
    link.step(1.0)  # watchdog (2 s after the last PULSE) plus 0.5 s of 0.3 m/s² deceleration
    assert sim.robot("r1").v_mps == 0.0
    last = link.sips()[-1]
    assert last.lvel == 0 and last.rvel == 0
    link.send(cmd_int(VEL, 150))  # a new command drives again
    link.step(1.0)
    assert sim.robot("r1").v_mps == pytest.approx(0.15)


def test_collision_stalls_the_robot_and_sets_both_stall_bits():
    sim = Simulation(box_world(watchdog_ms=0), seed=0)
    link = LockstepLink(sim)
    link.handshake()
    link.send(cmd_int(VEL, 400))
    link.step(10.0)  # 2.75 m to the wall at 0.4 m/s: long since arrived
    robot = sim.robot("r1")
    assert robot.x_m == pytest.approx(4.0 - robot.model.radius_m, abs=0.01), "stopped at the wall"
    sips = link.sips()
    assert sips[-1].left_stall and sips[-1].right_stall
    assert sips[-1].stall_bumpers == 0x0101
    assert not sips[0].left_stall
    assert sips[-1].lvel == 0
    link.send(cmd_int(VEL, -200))  # backing away clears the stall
    link.step(1.0)
    assert not link.sips()[-1].left_stall
    assert robot.x_m < 4.0 - robot.model.radius_m - 0.05


def test_long_drive_wraps_xpos_in_15_bits_and_unwraps_to_odometry():
    straight = OdometryError(left_wheel_scale=1.0, right_wheel_scale=1.0, track_scale=1.0, slip_sigma=0.005)
    sim = Simulation(corridor_world(40.0, straight), seed=0)
    link = LockstepLink(sim)
    link.handshake()
    link.send(cmd_int(RVEL, 0) + cmd_int(VEL, 2000))
    conv = sim.robot("r1").model.dist_conv_mm_per_unit
    ux, uy = Unwrapper(), Unwrapper()
    raws = []
    while sim.robot("r1").x_m < 37.0:
        link.step(0.5)
        link.send(pkt(PULSE))
        for s in link.sips():
            raws.append(s.xpos)
            ux.add(s.xpos)
            uy.add(s.ypos)
    odom_x, odom_y, _ = sim.odometry("r1")
    assert odom_x > 2 * 0x8000 * conv / 1000, "drove past two wraps"
    assert max(raws) <= 0x7FFF
    assert sum(1 for a, b in zip(raws, raws[1:], strict=False) if b < a - 0x4000) >= 2, "XPOS wrapped"
    assert ux.total * conv / 1000 == pytest.approx(odom_x, abs=0.002)
    assert uy.total * conv / 1000 == pytest.approx(odom_y, abs=0.002)


def test_vel2_drives_each_wheel():
    sim = Simulation(box_world(watchdog_ms=0), seed=0)
    link = LockstepLink(sim)
    link.handshake()
    link.send(cmd_vel2(-5, 5))  # left -100 mm/s, right +100 mm/s: turn left in place
    link.step(2.0)
    robot = sim.robot("r1")
    assert robot.v_mps == pytest.approx(0.0, abs=1e-9)
    assert robot.omega_radps == pytest.approx(0.2 / robot.model.wheel_base_m, rel=1e-6)
    link.send(cmd_vel2(10, 10))
    link.step(2.0)
    assert robot.v_mps == pytest.approx(0.2) and robot.omega_radps == pytest.approx(0.0, abs=1e-9)


def test_estop_stops_at_once_and_seto_resets_odometry():
    sim = Simulation(box_world(watchdog_ms=0), seed=0)
    link = LockstepLink(sim)
    link.handshake()
    link.send(cmd_int(VEL, 300))
    link.step(1.5)
    assert sim.robot("r1").v_mps > 0.25
    link.send(pkt(ESTOP))
    assert sim.robot("r1").v_mps == 0.0
    link.step(0.3)
    assert sim.odometry("r1")[0] > 0.2
    link.send(pkt(SETO))
    link.step(0.2)
    assert link.sips()[-1].xpos == 0


def test_sim_set_pose_teleports_the_true_pose_only_to_free_space():
    sim = Simulation(box_world(watchdog_ms=0), seed=0)
    link = LockstepLink(sim)
    link.handshake()
    link.send(pkt(224, b"\x3b" + struct.pack("<iii", 3000, 1000, 90)))
    assert sim.true_pose("r1")[:2] == (3.0, 1.0)
    assert sim.true_pose("r1")[2] == pytest.approx(math.pi / 2)
    link.send(pkt(224, b"\x3b" + struct.pack("<iii", 5000, 1000, 0)))  # outside the room: refused
    assert sim.true_pose("r1")[:2] == (3.0, 1.0)
    assert link.session.counters["bad_argument"] == 1


def test_malformed_traffic_is_ignored_counted_and_the_server_keeps_serving(served_robot):
    sock, reader, _ = connect_and_open(served_robot.port)
    counters = served_robot.server.counters
    try:
        good = cmd_int(VEL, 200)
        bad_checksum = good[:-1] + bytes([good[-1] ^ 0x55])
        sock.sendall(b"\x00\x13garbage\xfa\x00" + bad_checksum + pkt(0x77) + pkt(VEL, b"\x3b"))
        sock.sendall(good[:4])  # truncated: the rest never comes
        time.sleep(0.25)
        sock.sendall(b"\xfa\xfb\x01\xff" + good)  # a bad count byte, then a good command
        deadline = time.monotonic() + 3.0
        while time.monotonic() < deadline and served_robot.sim.robot("r1").v_mps < 0.15:
            assert reader.next_of(0x32, timeout_s=0.5) is not None, "SIPs stopped"
        assert served_robot.sim.robot("r1").v_mps >= 0.15, "the good VEL after the junk was obeyed"
        assert counters["bad_checksum"] >= 1
        assert counters["unknown_command"] == 1
        assert counters["bad_argument"] == 1
        assert counters["truncated"] == 1
        assert counters["bad_count"] >= 1
        assert counters["garbage_bytes"] >= 9
    finally:
        sock.close()


def test_vanished_client_mid_packet_frees_the_port_and_stops_the_robot(served_robot):
    sock, reader, _ = connect_and_open(served_robot.port)
    sock.sendall(cmd_int(VEL, 300))
    assert reader.next_of(0x32, timeout_s=1.0) is not None
    sock.sendall(cmd_int(VEL, 300)[:5])  # half a packet, then the client is gone (RST)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_LINGER, struct.pack("ii", 1, 0))
    sock.close()
    deadline = time.monotonic() + 2.0
    while served_robot.server.busy() and time.monotonic() < deadline:
        time.sleep(0.02)
    assert not served_robot.server.busy()
    assert served_robot.sim.robot("r1").targets == (0.0, 0.0), "robot told to stop when its client left"
    sock2, reader2, sync2 = connect_and_open(served_robot.port)
    try:
        assert sync2.startswith(b"MobileSim\0")
        assert reader2.next_of(0x32, timeout_s=1.0) is not None
    finally:
        sock2.close()


def test_second_client_is_turned_away_while_the_first_is_connected(served_robot):
    sock, reader, _ = connect_and_open(served_robot.port)
    try:
        other = socket.create_connection(("127.0.0.1", served_robot.port), timeout=1.0)
        other.settimeout(1.0)
        try:
            other.sendall(pkt(0))
            reply = other.recv(64)
        except ConnectionResetError:
            reply = b""
        assert reply == b"", "the second client should be closed, not served"
        other.close()
        assert reader.next_of(0x32, timeout_s=1.0) is not None, "the first client is still served"
        assert served_robot.server.counters["rejected_busy"] == 1
    finally:
        sock.close()


def test_pty_serves_a_pyserial_client(served_robot):
    pty = ArcosPtyServer(served_robot.sim, "r1").start()
    try:
        with serial.Serial(pty.device_path, 9600, timeout=0.2) as port:
            reader = PacketReader(port.read, eof_on_empty=False)
            for n in (0, 1, 2):
                port.write(pkt(n))
                got = reader.next(1.0)
                assert got is not None and got[0] == n
            port.write(cmd_int(1, 1) + cmd_int(VEL, 100))
            data = reader.next_of(0x32, timeout_s=1.0)
            assert data is not None
            sip = decode_sip(data)
            assert sip.flags & 0x01
            port.write(pkt(2))  # CLOSE: SIPs stop
            time.sleep(0.15)
            port.reset_input_buffer()
            reader.buf.clear()
            assert reader.next_of(0x32, timeout_s=0.4) is None
    finally:
        pty.stop()


def test_enable_0_holds_the_motors_and_sonar_0_silences_the_ring():
    sim = Simulation(box_world(watchdog_ms=0), seed=0)
    link = LockstepLink(sim)
    link.handshake()
    link.send(cmd_int(ENABLE, 0) + cmd_int(VEL, 300) + cmd_int(28, 0))
    link.step(1.0)
    sips = link.sips()
    assert sim.robot("r1").v_mps == 0.0
    assert not sips[-1].flags & 0x01 and not sips[-1].flags & 0x1E
    assert all(not s.sonar for s in sips[1:])
    link.send(cmd_int(ENABLE, 1) + cmd_int(28, 1))
    link.step(1.0)
    sips = link.sips()
    assert sim.robot("r1").v_mps > 0.25
    assert sips[-1].flags & 0x01 and sips[-1].flags & 0x1E
    assert sum(len(s.sonar) for s in sips) >= 40


def test_head_and_move_position_modes_use_the_odometry():
    err = OdometryError(left_wheel_scale=1.0, right_wheel_scale=1.0, track_scale=1.0, slip_sigma=0.0)
    sim = Simulation(box_world(watchdog_ms=0, odometry_error=err), seed=0)
    link = LockstepLink(sim)
    link.handshake()
    link.send(cmd_int(12, 90))  # HEAD 90°
    link.step(4.0)
    assert sim.odometry("r1")[2] == pytest.approx(math.pi / 2, abs=0.01)
    assert sim.robot("r1").omega_radps == 0.0
    link.send(cmd_int(13, -45))  # DHEAD -45°
    link.step(3.0)
    assert sim.odometry("r1")[2] == pytest.approx(math.pi / 4, abs=0.01)
    link.send(cmd_int(8, 500))  # MOVE 500 mm
    link.step(6.0)
    x, y, _ = sim.odometry("r1")
    assert math.hypot(x, y) == pytest.approx(0.5, abs=0.01)
    assert sim.robot("r1").v_mps == 0.0


def test_open_without_argument_after_sync2_as_p2os_does():
    sim = Simulation(box_world(), seed=0)
    link = LockstepLink(sim)
    for n in (0, 1, 2):
        link.send(pkt(n))
        assert link.reader.next(0.0)[0] == n
    link.send(pkt(1) + pkt(PULSE))  # OPEN with no argument, then PULSE
    link.step(0.3)
    assert len(link.sips()) == 3


def test_a_new_client_finding_sips_running_closes_and_handshakes_again():
    sim = Simulation(box_world(), seed=0)
    link = LockstepLink(sim)
    link.handshake()
    link.step(0.3)
    assert link.sips()
    link.send(pkt(PULSE))  # a client's SYNC0 is a PULSE to an open robot: no reply, SIPs continue
    link.step(0.1)
    assert link.sips() and link.reader.next(0.0) is None
    link.send(cmd_int(2, 1))  # so it sends CLOSE (ARIA's tryHarder) and starts over
    link.step(0.3)
    assert not link.sips()
    link.handshake()
    link.step(0.2)
    assert len(link.sips()) == 2
    assert link.session.counters["not_open"] == 0


@pytest.mark.parametrize(("model", "dist_conv", "range_conv"), [("p2dx", 0.84, 0.268), ("p3dx-sh", 1.0, 1.0)])
def test_other_models_report_their_own_subclass_and_conversion_factors(model, dist_conv, range_conv):
    world = box_world(watchdog_ms=0, sonar=SonarBehaviour(sigma_m=0, sigma_rel=0, p_max_range=0, p_short=0))
    world = world.model_copy(update={"robots": (world.robots[0].model_copy(update={"model": model}),)})
    sim = Simulation(world, seed=0)
    link = LockstepLink(sim)
    for n in (0, 1):
        link.send(pkt(n))
        link.reader.next(0.0)
    link.send(pkt(2))
    assert link.reader.next(0.0)[1].split(b"\0")[:3] == [b"MobileSim", b"Pioneer", model.encode()]
    link.send(cmd_int(1, 1) + cmd_int(VEL, 250))
    link.step(3.0)
    link.send(pkt(STOP))
    link.step(1.5)
    sips = link.sips()
    odom_x_mm = sim.odometry("r1")[0] * 1000
    assert sips[-1].xpos == round(odom_x_mm / dist_conv)
    side_mm = (2.0 - 0.136) * 1000  # unit 0 looks left at the north wall, head-on
    last_0 = [s.sonar[0] for s in sips if 0 in s.sonar][-1]
    assert last_0 * range_conv == pytest.approx(side_mm, abs=2 * range_conv + 1)


def test_the_estop_button_stops_the_robot_and_shows_in_the_sip_flags():
    sim = Simulation(box_world(watchdog_ms=0), seed=0)
    link = LockstepLink(sim)
    link.handshake()
    link.send(cmd_int(VEL, 300))
    link.step(1.5)
    assert not link.sips()[-1].flags & 0x20
    sim.press_estop_button("r1")
    link.step(0.5)
    assert sim.robot("r1").v_mps == 0.0
    flags = link.sips()[-1].flags
    assert flags & 0x20 and not flags & 0x01, "button flag set, motors disabled"
    link.send(cmd_int(ENABLE, 1))  # refused while the button is down
    link.step(0.5)
    assert sim.robot("r1").v_mps == 0.0
    sim.press_estop_button("r1", False)
    link.step(0.5)
    assert sim.robot("r1").v_mps == 0.0 and not link.sips()[-1].flags & 0x20, "released, still disabled"
    link.send(cmd_int(ENABLE, 1))
    link.step(1.5)
    assert sim.robot("r1").v_mps > 0.25, "enabled again, the VEL set-point holds"


def test_dchead_turns_relative_to_the_current_heading_setpoint():
    err = OdometryError(left_wheel_scale=1.0, right_wheel_scale=1.0, track_scale=1.0, slip_sigma=0.0)
    sim = Simulation(box_world(watchdog_ms=0, odometry_error=err), seed=0)
    link = LockstepLink(sim)
    link.handshake()
    link.send(cmd_int(12, 30) + cmd_int(22, 30))  # HEAD 30°, then DCHEAD +30° on top of the set-point
    link.step(4.0)
    assert sim.odometry("r1")[2] == pytest.approx(math.radians(60), abs=0.01)


def test_random_traffic_never_breaks_the_session():
    sim = Simulation(box_world(), seed=0)
    link = LockstepLink(sim)
    link.handshake()
    rng = np.random.default_rng(7)
    for k in range(1500):
        kind = k % 3
        if kind == 0:  # well-framed packet, random command and data
            data = rng.integers(0, 256, rng.integers(0, 12)).astype(np.uint8).tobytes()
            link.send(pkt(int(rng.integers(3, 256)), data))
        elif kind == 1:  # raw garbage
            link.send(rng.integers(0, 256, rng.integers(1, 30)).astype(np.uint8).tobytes())
        else:  # a good packet cut short
            link.send(cmd_int(VEL, int(rng.integers(-500, 500)))[: int(rng.integers(1, 6))])
        if k % 50 == 0:
            link.step(0.2)
    link.step(0.3)
    link.sips()
    assert link.session.counters["handler_error"] == 0
    if not link.session.is_open:  # random bytes may have carried a CLOSE
        link.handshake()
    link.send(pkt(0))  # PULSE keeps the session
    link.step(0.3)
    assert link.sips(), "SIPs still flow"
