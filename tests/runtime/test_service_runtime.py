"""The service runtime against a real router and real service processes."""

from __future__ import annotations

import os
import random
import time

import pytest
import zenoh

from schemas.messages import CameraFrame, Health, Odometry, VelocityCommand
from services.runtime import Bus
from services.runtime.settings import ServiceSettings
from tests.support import Inbox, wait_for

RELAY = "tests.runtime.relay_adapter"


def _cmd(v: float = 0.1) -> VelocityCommand:
    return VelocityCommand(stamp_ns=time.time_ns(), robot_id="relay-in", v_mps=v, omega_radps=0.0)


def _relay_is_serving(bus: Bus, out: Inbox, v: float) -> bool:
    bus.put(bus.keys.cmd_vel("relay-in"), _cmd(v), kind="command")
    with out.lock:
        return any(abs(m.v_mps - v) < 1e-9 for m in out.items)


def _latest_health(bus: Bus, service: str, instance: str, timeout_s: float = 6.0) -> Health:
    got: list[Health] = []
    sub = bus.subscribe(bus.keys.health(service, instance), Health, lambda h, _k: got.append(h))
    wait_for(lambda: got, timeout_s, f"a health report from {service}/{instance}")
    sub.undeclare()
    return got[-1]


def test_malformed_payloads_are_dropped_and_counted_while_the_service_keeps_serving(bus, start_service):
    start_service(RELAY, "a")
    out = Inbox()
    bus.subscribe(bus.keys.cmd_vel("relay-out"), VelocityCommand, out)
    frames = Inbox()
    bus.subscribe(bus.keys.frame("relay-out"), CameraFrame, frames)
    wait_for(lambda: _relay_is_serving(bus, out, 0.1), 10.0, "the relay to serve")

    rng = random.Random(7)
    odom = Odometry(stamp_ns=1, robot_id="x", x_m=0, y_m=0, theta_rad=0, v_mps=0, omega_radps=0).encode()
    bad_payloads = [
        bytes(rng.getrandbits(8) for _ in range(200)),  # random bytes
        odom,  # another schema
        _cmd(0.5).encode().replace(b"0.5", b"NaN"),  # NaN
        _cmd(0.5).encode().replace(b"0.5", b"Infinity"),  # inf
        b"{" + b" " * (10 * 1024 * 1024) + b"}",  # 10 MB
        b"",
    ]
    for key in (bus.keys.cmd_vel("relay-in"), bus.keys.frame("relay-in")):
        for payload in bad_payloads:
            # BLOCK: zenoh itself may drop a 10 MB sample under DROP congestion control; the test wants arrival.
            bus.session.put(key, payload, congestion_control=zenoh.CongestionControl.BLOCK)
            time.sleep(0.02)  # frames are latest-only: give each its own turn
    wait_for(lambda: _relay_is_serving(bus, out, 0.2), 10.0, "the relay to keep serving after bad input")
    good = CameraFrame(
        stamp_ns=1, cam_id="relay-in", seq=1, width=2, height=1, pixel_format="gray8", pixels=b"ab"
    )
    bus.put(bus.keys.frame("relay-in"), good)
    wait_for(lambda: len(frames) > 0, 5.0, "a valid frame relayed")
    assert all(m.v_mps in (0.1, 0.2) for m in out.items), "a malformed command got through"

    def dropped_all() -> Health | None:
        h = _latest_health(bus, "relay", "a")
        return h if h.dropped >= 2 * len(bad_payloads) else None

    health = wait_for(dropped_all, 10.0, "health to count every dropped payload")

    assert health.errors == 0
    assert health.received >= 2


def test_publisher_and_subscriber_resume_within_5_s_after_a_router_restart(router, bus):
    got = Inbox()
    with Bus(bus.config) as sub_bus:
        sub_bus.subscribe(sub_bus.keys.cmd_vel("r"), VelocityCommand, got)
        pub = bus.publisher(bus.keys.cmd_vel("r"), VelocityCommand)

        def delivered() -> bool:
            pub.put(VelocityCommand(stamp_ns=1, robot_id="r", v_mps=0.0, omega_radps=0.0))
            return len(got) > 0

        wait_for(delivered, 5.0, "first delivery")
        router.stop()
        time.sleep(0.5)
        with got.lock:
            got.items.clear()
        router.start()
        t0 = time.monotonic()
        wait_for(delivered, 5.0, "delivery after the router restart", interval_s=0.1)
        assert time.monotonic() - t0 <= 5.0


def test_liveliness_shows_a_killed_service_gone_within_2_s(bus, start_service):
    svc = start_service(RELAY, "victim")
    gone: list[float] = []
    bus.watch_alive(
        bus.keys.alive("relay", "victim"), lambda _k, alive: None if alive else gone.append(time.monotonic())
    )
    time.sleep(0.3)
    t0 = time.monotonic()
    svc.kill()
    wait_for(lambda: gone, 4.0, "the liveliness token to go")
    assert gone[0] - t0 <= 2.0


def test_service_stops_cleanly_on_sigterm(start_service):
    svc = start_service(RELAY, "polite")
    assert svc.stop() == 0
    assert "stopped" in svc.log()


def test_settings_come_from_defaults_then_yaml_then_environment(tmp_path, monkeypatch):
    class Demo(ServiceSettings):
        port: str = "socket://127.0.0.1:8101"
        rate_hz: float = 10.0
        cams: list[str] = ["cam0"]

    assert Demo.load("demo").rate_hz == 10.0
    cfg = tmp_path / "demo.yaml"
    cfg.write_text("rate_hz: 5\ncams: [a, b]\n")
    assert Demo.load("demo", cfg).cams == ["a", "b"]
    monkeypatch.setenv("INTERCEPT_DEMO_RATE_HZ", "7")
    loaded = Demo.load("demo", cfg)
    assert (loaded.rate_hz, loaded.cams) == (7.0, ["a", "b"])
    cfg.write_text("no_such_field: 1\n")
    with pytest.raises(ValueError, match="no_such_field"):
        Demo.load("demo", cfg)


def test_a_service_cannot_start_without_a_router_and_says_why(free_port, tmp_path):
    import subprocess
    import sys

    from tests.support import REPO, child_env

    env = child_env(f"tcp/127.0.0.1:{free_port()}")
    out = subprocess.run(
        [sys.executable, "-m", "services.cli", "service", RELAY, "--id", "lonely"],
        cwd=REPO,
        env=env,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert out.returncode != 0
    assert "cannot reach the zenoh router" in out.stderr
    assert os.path.exists(REPO / "deploy" / "zenoh" / "router.json5")
