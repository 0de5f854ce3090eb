"""The bridge's pure core: odometry wrap-around, scaling, command gate, command schedule, link watch."""

from __future__ import annotations

import math

import pytest

from schemas.robot_model import robot_model
from services.bridge import arcos, core
from services.bridge.sip import parse_config, parse_sip, parse_sync2
from tests.bridge.arcos_ref import ref_sip

MS = 1_000_000
P3DX = robot_model("p3dx")


def _sip(model=P3DX, **fields):
    return parse_sip(ref_sip(**fields)[4:-2], model)


def test_sip_scaling_uses_the_models_conversion_factors() -> None:
    sip = _sip(x=1000, th=1024, lvel=200, rvel=300, battery_dv=125, sonars={2: 1500})
    pose = core.OdometryIntegrator(P3DX).update(sip)
    assert pose.x_m == pytest.approx(1000 * 0.485 / 1000)
    assert pose.theta_rad == pytest.approx(1024 * 0.001534)
    assert sip.v_mps == pytest.approx(0.25)
    assert sip.omega_radps == pytest.approx(100 / 2 * 0.0056)
    assert sip.battery_v == pytest.approx(12.5)
    assert sip.sonar_ranges_m == {2: pytest.approx(1.5)}
    p2dx = parse_sip(ref_sip(sonars={2: 1000})[4:-2], robot_model("p2dx"))
    assert p2dx.sonar_ranges_m[2] == pytest.approx(0.268)  # RangeConvFactor 0.268 on the p2dx


def test_sip_reads_optional_rotvel_and_battery_x10_when_present() -> None:
    sip = _sip(lvel=0, rvel=100, rotvel_tenth_deg=-455, battery_x10=131)
    assert sip.omega_radps == pytest.approx(math.radians(-45.5))
    assert sip.battery_v == pytest.approx(13.1)


def test_sip_stall_bumper_and_flag_bits() -> None:
    sip = _sip(stall_bumpers=(0b0000_0111 << 8) | 0b0000_1001, flags=0x0021)
    assert sip.left_stall and sip.right_stall
    assert sip.rear_bumpers == 0b100 and sip.front_bumpers == 0b011
    assert sip.motors_enabled and sip.estop_pressed and not sip.sonar_on


def test_odometry_unwraps_15_bit_positions_over_a_long_drive() -> None:
    """Drive 40 m forward then back in 30-count steps: the raw counts wrap several times."""
    integ = core.OdometryIntegrator(P3DX)
    counts = 0
    step = 30
    n = int(40_000 / (step * 0.485))
    for direction in (1, -1):
        for _ in range(n):
            counts += direction * step
            pose = integ.update(_sip(x=counts & 0x7FFF, y=(-counts) & 0x7FFF))
            assert pose.x_m == pytest.approx(counts * 0.485 / 1000, abs=1e-6)
            assert pose.y_m == pytest.approx(-counts * 0.485 / 1000, abs=1e-6)
        if direction == 1:
            assert counts > 2 * 0x8000  # really wrapped, twice
    assert pose.x_m == pytest.approx(0.0, abs=1e-6)


def test_odometry_first_sip_reads_position_as_signed_15_bit() -> None:
    pose = core.OdometryIntegrator(P3DX).update(_sip(x=0x7FFF - 99, y=100))
    assert pose.x_m == pytest.approx(-100 * 0.485 / 1000)
    assert pose.y_m == pytest.approx(100 * 0.485 / 1000)


def test_odometry_stays_continuous_across_a_reconnect_that_reset_the_robot() -> None:
    integ = core.OdometryIntegrator(P3DX)
    integ.update(_sip(x=2000, y=1000, th=1024))  # 90 deg
    before = integ.update(_sip(x=2100, y=1000, th=1024))
    integ.rebase()
    after = integ.update(_sip(x=0, y=0, th=0))  # the robot restarted its odometry
    assert (after.x_m, after.y_m, after.theta_rad) == pytest.approx(
        (before.x_m, before.y_m, before.theta_rad)
    )
    moved = integ.update(_sip(x=round(100 / 0.485), y=0, th=0))  # 0.1 m along the robot's new +x
    assert moved.x_m == pytest.approx(before.x_m + 0.1 * math.cos(before.theta_rad), abs=1e-3)
    assert moved.y_m == pytest.approx(before.y_m + 0.1 * math.sin(before.theta_rad), abs=1e-3)


def test_sonar_message_only_when_fresh_readings() -> None:
    assert core.sonar_message("r1", 5, _sip(), 4.335) is None
    msg = core.sonar_message("r1", 5, _sip(sonars={0: 500, 7: 4335}), 4.335)
    assert msg is not None and msg.stamp_ns == 5 and msg.ranges_m == {0: 0.5, 7: pytest.approx(4.335)}


def test_config_packet_fields_in_reference_order() -> None:
    import struct

    data = b"Pioneer\0p3dx\0SIM\0" + bytes((0,)) + struct.pack("<5H", 9999, 9999, 9999, 9999, 9999)
    data += (
        b"MobileSim\0"
        + bytes((100, 0, 0))
        + struct.pack("<HH", 0, 1)
        + bytes((1,))
        + struct.pack("<HH", 0, 0)
    )
    data += struct.pack("<H", 2000) + bytes((0,)) + struct.pack("<4H", 0, 0, 0, 0)
    data += struct.pack("<4H", 150, 3000, 100, 100) + struct.pack("<3H", 0, 0, 0)
    data += struct.pack("<2H", 300, 300) + struct.pack("<3H", 0, 0, 0) + bytes((5, 5, 0, 0, 2, 0))
    data += struct.pack("<h", 0) + bytes((0, 0)) + struct.pack("<HH", 0, 0) + b"S.0\0"
    cfg = parse_config(data)
    assert (cfg.robot_class, cfg.subclass, cfg.serial, cfg.name) == ("Pioneer", "p3dx", "SIM", "MobileSim")
    assert (cfg.watchdog_ms, cfg.sip_cycle_ms, cfg.rot_vel_max_deg_s, cfg.trans_vel_max_mm_s) == (
        2000,
        100,
        150,
        3000,
    )
    assert (cfg.trans_accel_mm_s2, cfg.autobaud, cfg.firmware) == (300, 2, "S.0")
    short = parse_config(b"Pioneer\0p3dx\0")  # truncated: the rest reads as zeros
    assert short.watchdog_ms == 0 and short.firmware == ""


def test_sync2_reply_gives_name_class_lowercased_subclass() -> None:
    assert parse_sync2(b"MobileSim\0Pioneer\0P3DX\0") == ("MobileSim", "Pioneer", "p3dx")


def test_velocity_limits_take_the_tightest_source() -> None:
    cfg = parse_config(b"P\0p3dx\0S\0" + bytes(200))
    lim = core.velocity_limits(P3DX, 5.0, 10.0, cfg)  # zeros in CONFIG mean "no limit from firmware"
    assert lim == core.VelocityLimits(2.2, pytest.approx(math.radians(500)))
    assert core.clamp_velocity(-3.0, 20.0, lim) == (-2.2, pytest.approx(math.radians(500)))
    assert core.clamp_velocity(math.nan, math.inf, lim) == (0.0, 0.0)


def test_gate_stops_when_commands_stop_for_the_timeout() -> None:
    gate = core.CommandGate(core.VelocityLimits(1.0, 1.0), timeout_ns=500 * MS)
    assert gate.setpoint(0).reason == "no_command"
    gate.command(0.5, 0.2, received_ns=1000 * MS)
    assert gate.setpoint(1500 * MS) == core.Setpoint(0.5, 0.2, "command")
    sp = gate.setpoint(1501 * MS)
    assert sp.is_stop and sp.reason == "timeout"


def test_gate_estop_latches_over_commands_until_cleared() -> None:
    gate = core.CommandGate(core.VelocityLimits(1.0, 1.0))
    gate.command(0.5, 0.0, received_ns=0)
    assert gate.estop(True, "console")
    gate.command(0.5, 0.0, received_ns=1)
    assert gate.setpoint(2).reason == "estop"
    assert not gate.estop(True, "alarm")  # already latched
    assert gate.estop(False)
    assert gate.setpoint(3).reason == "no_command"  # the command sent during the e-stop is not resumed
    gate.command(0.3, 0.0, received_ns=4)
    assert gate.setpoint(5).v_mps == 0.3


def test_gate_clamps_commands_to_limits() -> None:
    gate = core.CommandGate(core.VelocityLimits(0.5, 1.0))
    gate.command(2.0, -3.0, received_ns=0)
    assert gate.setpoint(1) == core.Setpoint(0.5, -1.0, "command")


def _decode(packets: list[bytes]) -> list[tuple[int, int | None]]:
    out = []
    for p in packets:
        parser = arcos.PacketParser()
        (pkt,) = parser.feed(p)
        out.append((pkt.ptype, arcos.decode_int_arg(pkt.data) if pkt.data else None))
    return out


def test_schedule_sends_vel_rvel_refreshes_then_hard_stops_on_timeout() -> None:
    sched = core.CommandSchedule(P3DX)
    go = core.Setpoint(0.4, math.radians(-20), "command")
    assert _decode(sched.tick(go, 0)) == [(arcos.VEL, 400), (arcos.RVEL, -20)]
    assert sched.tick(go, 100 * MS) == []
    assert _decode(sched.tick(go, 200 * MS)) == [(arcos.VEL, 400), (arcos.RVEL, -20)]
    stop = core.Setpoint(0.0, 0.0, "timeout")
    assert _decode(sched.tick(stop, 520 * MS)) == [(arcos.ESTOP, None), (arcos.VEL, 0), (arcos.RVEL, 0)]
    sent = [_decode(sched.tick(stop, t * MS)) for t in range(540, 3000, 20)]
    flat = [p for tick in sent for p in tick]
    assert flat.count((arcos.VEL, 0)) == 2  # the stop is repeated twice more, then only PULSE
    assert (arcos.PULSE, None) in flat and (arcos.ESTOP, None) not in flat


def test_schedule_vel2_mode_splits_into_wheels() -> None:
    sched = core.CommandSchedule(P3DX, mode="vel2")
    (packet,) = sched.tick(core.Setpoint(0.2, 0.5, "command"), 0)
    value = arcos.decode_int_arg(packet[4:7]) & 0xFFFF
    left, right = (value >> 8) - 256 * ((value >> 8) > 127), (value & 0xFF) - 256 * ((value & 0xFF) > 127)
    half = 1 / 0.0056  # mm
    assert left == round((200 - 0.5 * half) / 20) and right == round((200 + 0.5 * half) / 20)


def test_link_watch_declares_loss_after_two_seconds_without_sip() -> None:
    watch = core.LinkWatch()
    watch.start(0)
    assert not watch.lost(1999 * MS)
    assert watch.lost(2001 * MS)  # never got a first SIP
    watch.sip(3000 * MS)
    assert not watch.lost(4900 * MS) and watch.lost(5001 * MS)
    assert watch.age_s(3500 * MS) == pytest.approx(0.5)
