"""Default-deny access control on a real router, checked by arrival: what is denied never reaches an
authorized subscriber, and what is allowed does (so each test can fail)."""

from __future__ import annotations

import time

from schemas.messages import CameraFrame, EStop, Target, VelocityCommand
from services.runtime import Bus
from tests.deploy.conftest import send, send_both_ways
from tests.support import Inbox, wait_for

QUIET_S = 0.4


def _cmd(tag: float) -> VelocityCommand:
    return VelocityCommand(stamp_ns=time.time_ns(), robot_id="r1", v_mps=tag, omega_radps=0.0)


def _target(target_id: str, cam: str = "cam0") -> Target:
    return Target(
        stamp_ns=time.time_ns(), target_id=target_id, cam_id=cam, pixel=(10.0, 20.0), source="alarm"
    )


def _frame(cam: str, seq: int) -> CameraFrame:
    return CameraFrame(
        stamp_ns=time.time_ns(), cam_id=cam, seq=seq, width=4, height=2, pixel_format="gray8", pixels=bytes(8)
    )


def _deliver_until(publish, arrived, what: str, timeout_s: float = 10.0) -> None:
    """Publish repeatedly until it arrives (subscriptions take a moment to reach the router)."""

    def attempt() -> bool:
        publish()
        return wait_until(arrived, 0.2)

    wait_for(attempt, timeout_s, what)


def wait_until(predicate, timeout_s: float) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(0.02)
    return bool(predicate())


def test_camera_identity_cannot_command_the_robot_but_the_navigator_can(session) -> None:
    bridge: Bus = session("bridge-r1")
    inbox = Inbox()
    bridge.subscribe(bridge.keys.cmd_vel("r1"), VelocityCommand, inbox)
    navigator, camera = session("navigator-r1"), session("camera-cam0")
    key = navigator.keys.cmd_vel("r1")
    _deliver_until(
        lambda: send(navigator, key, _cmd(0.1), "command"),
        lambda: inbox.has(lambda m: m.v_mps == 0.1),
        "the navigator's command at the bridge",
    )
    for _ in range(5):
        send_both_ways(camera, key, _cmd(0.7), "command")
    _deliver_until(
        lambda: send(navigator, key, _cmd(0.2), "command"),
        lambda: inbox.has(lambda m: m.v_mps == 0.2),
        "the navigator's later command",
    )
    time.sleep(QUIET_S)
    assert not inbox.has(lambda m: m.v_mps == 0.7), "a camera's velocity command reached the bridge"


def test_camera_identity_cannot_submit_targets_or_estop_but_alarm_and_console_can(session) -> None:
    navigator: Bus = session("navigator-r1")
    targets, estops = Inbox(), Inbox()
    navigator.subscribe(navigator.keys.target("*"), Target, targets)
    for key in navigator.keys.estop_listen("r1"):
        navigator.subscribe(key, EStop, estops)
    alarm, console, camera = session("alarm-siren1"), session("console-main"), session("camera-cam0")
    tkey = alarm.keys.target("cam0")
    _deliver_until(
        lambda: send(alarm, tkey, _target("alarm-1"), "command"),
        lambda: targets.has(lambda m: m.target_id == "alarm-1"),
        "the alarm's target",
    )
    for _ in range(5):
        send_both_ways(camera, tkey, _target("camera-1"), "command")
        send_both_ways(
            camera,
            camera.keys.estop("*"),
            EStop(stamp_ns=1, robot_id="*", engaged=True, source="cli"),
            "command",
        )
    _deliver_until(
        lambda: send(console, tkey, _target("console-1"), "command"),
        lambda: targets.has(lambda m: m.target_id == "console-1"),
        "the console's target",
    )
    estop = EStop(stamp_ns=2, robot_id="r1", engaged=True, source="alarm", reason="alarm")
    _deliver_until(
        lambda: send(alarm, alarm.keys.estop("r1"), estop, "command"),
        lambda: estops.has(lambda m: m.source == "alarm"),
        "the alarm's e-stop",
    )
    time.sleep(QUIET_S)
    assert not targets.has(lambda m: m.target_id == "camera-1"), "a camera's target reached the navigator"
    assert not estops.has(lambda m: m.source == "cli"), "a camera's e-stop reached the navigator"


def test_camera_publishes_only_its_own_frames_and_only_authorized_identities_read_them(session) -> None:
    console: Bus = session("console-main")
    seen = Inbox()
    console.subscribe(console.keys.frame("*"), CameraFrame, seen)
    snoop = Inbox()
    localizer = session("localizer-r1")  # a valid certificate, but frames are not among its arrows
    localizer.subscribe(localizer.keys.frame("*"), CameraFrame, snoop)
    cam0, cam1 = session("camera-cam0"), session("camera-cam1")
    seq = iter(range(1, 10_000))
    _deliver_until(
        lambda: send(cam0, cam0.keys.frame("cam0"), _frame("cam0", next(seq)), "frame"),
        lambda: seen.has(lambda m: m.cam_id == "cam0"),
        "cam0's frame at the console",
    )
    for i in range(5):
        send_both_ways(cam0, cam0.keys.frame("cam1"), _frame("cam1", 100 + i), "frame")  # impersonating cam1
    _deliver_until(
        lambda: send(cam1, cam1.keys.frame("cam1"), _frame("cam1", next(seq)), "frame"),
        lambda: seen.has(lambda m: m.cam_id == "cam1"),
        "cam1's own frame at the console",
    )
    time.sleep(QUIET_S)
    assert not seen.has(lambda m: m.cam_id == "cam1" and m.seq >= 100), "cam0 published frames as cam1"
    assert not snoop.items, "an identity without the right read camera frames"
