"""Three routers on loopback standing for three hosts (camera host, robot computer, server hub), linked by
mutual TLS: access rules hold across routers, and traffic resumes after the hub's router restarts."""

from __future__ import annotations

import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest

from schemas.messages import CameraFrame, Target, VelocityCommand
from services.deploy.certs import make_certs
from services.deploy.site import endpoint, router_config, write_json5
from services.runtime import Bus, BusConfig
from tests.deploy.conftest import IDENTITIES, send, send_both_ways, start_router, stop
from tests.support import free_port_number, wait_for

HOSTS = ("server", "camhost", "robot")
RESUME_S = 5.0


@dataclass
class Site:
    tls: Path
    ports: dict[str, int]
    configs: dict[str, Path]
    logs: Path
    procs: dict

    def start(self, host: str) -> None:
        self.procs[host] = start_router(
            self.configs[host], self.ports[host], self.logs / f"router-{host}.log"
        )

    def bus(self, host: str, identity: str) -> Bus:
        cfg = BusConfig(
            zenoh_connect=[endpoint("127.0.0.1", self.ports[host])], tls_dir=self.tls, identity=identity
        )
        return Bus(cfg, open_timeout_s=10.0)


@pytest.fixture
def site(tmp_path: Path) -> Iterator[Site]:
    tls = tmp_path / "tls"
    make_certs(tls, "multi", IDENTITIES, {h: ["127.0.0.1"] for h in HOSTS})
    ports = {h: free_port_number() for h in HOSTS}
    configs = {}
    for h in HOSTS:
        connect = [] if h == "server" else [endpoint("127.0.0.1", ports["server"])]
        cfg = router_config(IDENTITIES, list(HOSTS), h, tls, [endpoint("127.0.0.1", ports[h])], connect)
        configs[h] = write_json5(tmp_path / f"router-{h}.json5", cfg, h)
    s = Site(tls, ports, configs, tmp_path, {})
    for h in HOSTS:
        s.start(h)
    yield s
    for proc in s.procs.values():
        stop(proc)


def _frame(seq: int) -> CameraFrame:
    return CameraFrame(
        stamp_ns=time.time_ns(),
        cam_id="cam0",
        seq=seq,
        width=4,
        height=2,
        pixel_format="gray8",
        pixels=bytes(8),
    )


def _cmd(v: float) -> VelocityCommand:
    return VelocityCommand(stamp_ns=time.time_ns(), robot_id="r1", v_mps=v, omega_radps=0.0)


def _target(target_id: str) -> Target:
    return Target(
        stamp_ns=time.time_ns(), target_id=target_id, cam_id="cam0", pixel=(1.0, 2.0), source="alarm"
    )


def test_rules_hold_across_routers_and_traffic_resumes_after_the_hub_restarts(site: Site) -> None:
    camera = site.bus("camhost", "camera-cam0")
    bridge, navigator = site.bus("robot", "bridge-r1"), site.bus("robot", "navigator-r1")
    console, alarm = site.bus("server", "console-main"), site.bus("server", "alarm-siren1")
    try:
        frames: list[CameraFrame] = []
        cmds: list[VelocityCommand] = []
        targets: list[Target] = []
        console.subscribe(console.keys.frame("*"), CameraFrame, lambda m, _k: frames.append(m))
        bridge.subscribe(bridge.keys.cmd_vel("r1"), VelocityCommand, lambda m, _k: cmds.append(m))
        navigator.subscribe(navigator.keys.target("*"), Target, lambda m, _k: targets.append(m))
        seq = iter(range(10**6))

        def frame_arrives() -> bool:
            n = len(frames)
            send(camera, camera.keys.frame("cam0"), _frame(next(seq)), "frame")
            time.sleep(0.05)
            return len(frames) > n

        wait_for(frame_arrives, 15.0, "cam0's frames at the console across two routers")
        # The camera, on its own router, tries to drive the robot and to send a target; both are denied at the
        # camera host's router, while the alarm's target crosses to the robot's router.
        for _ in range(5):
            send_both_ways(camera, camera.keys.cmd_vel("r1"), _cmd(0.9), "command")
            send_both_ways(camera, camera.keys.target("cam0"), _target("from-camera"), "command")
        wait_for(
            lambda: (
                send(alarm, alarm.keys.target("cam0"), _target("from-alarm"), "command")
                or any(t.target_id == "from-alarm" for t in targets)
            ),
            10.0,
            "the alarm's target at the robot",
        )
        wait_for(
            lambda: (
                send(navigator, navigator.keys.cmd_vel("r1"), _cmd(0.1), "command")
                or any(c.v_mps == 0.1 for c in cmds)
            ),
            10.0,
            "the navigator's command at the bridge",
        )
        time.sleep(0.4)
        assert not any(c.v_mps == 0.9 for c in cmds), "the camera's velocity command reached the bridge"
        assert not any(t.target_id == "from-camera" for t in targets), "the camera's target reached the robot"

        # Cut the hub: the server's router dies and comes back; the other routers redial, clients reconnect.
        stop(site.procs["server"])
        site.start("server")
        t0 = time.monotonic()
        wait_for(frame_arrives, RESUME_S, f"frames at the console within {RESUME_S} s of the hub's restart")
        resumed_s = time.monotonic() - t0
        print(f"traffic resumed {resumed_s:.2f} s after the hub router was back")
        assert resumed_s < RESUME_S
    finally:
        for bus in (camera, bridge, navigator, console, alarm):
            bus.close()
