"""Three hosts in network namespaces made by this test (camera host, robot computer, server), each with its
own router, linked by veth pairs carrying mutual TLS. Real services: the camera grabber on a real clip (camera
host); the simulator's robot, its ARCOS bridge (robot computer); a recorder-identity observer (server).
Cutting a link (`ip link set ... down`) stops only that host's traffic; restoring it → traffic resumes
within 5 s. Addresses (10.77.x.y) exist only inside the test's namespaces; no other interface is touched.
Needs root and `ip netns`: otherwise it is skipped, loudly.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import pytest
import yaml

from services.deploy.certs import make_certs
from services.deploy.site import endpoint, router_config, write_json5
from tests.deploy.conftest import IDENTITIES
from tests.support import REPO, SHARED_DATA, wait_for

RESUME_S = 5.0
CUT_S = 3.0
PORT = 7447  # inside the test's own namespaces: nothing else listens there
CLIP = SHARED_DATA / "highway-cam-320x240.avi"
TAG = f"ic{os.getpid() % 100000}"
NS = {h: f"{TAG}-{h}" for h in ("srv", "cam", "rob")}
# (host, its interface, its address, server's interface, server's address)
LINKS = {
    "cam": ("c" + TAG, "10.77.1.1", "sc" + TAG, "10.77.1.2"),
    "rob": ("r" + TAG, "10.77.2.1", "sr" + TAG, "10.77.2.2"),
}


def _ip(*args: str) -> None:
    subprocess.run(["ip", *args], check=True, capture_output=True, timeout=10)


def _namespaces_permitted() -> str | None:
    if os.geteuid() != 0 or shutil.which("ip") is None:
        return "needs root and iproute2"
    probe = f"{TAG}-probe"
    try:
        _ip("netns", "add", probe)
        _ip("netns", "del", probe)
    except (subprocess.CalledProcessError, OSError) as exc:
        return f"`ip netns add` is not permitted here ({exc})"
    return None


@dataclass
class Hosts:
    tmp: Path
    tls: Path
    procs: list[subprocess.Popen] = field(default_factory=list)
    events: list[tuple[float, str]] = field(default_factory=list)
    lock: threading.Lock = field(default_factory=threading.Lock)

    def run(self, host: str, name: str, argv: list[str], stdin=None) -> subprocess.Popen:
        env = {
            **os.environ,
            "PYTHONUNBUFFERED": "1",
            "INTERCEPT_ZENOH_CONNECT": f'["{endpoint("127.0.0.1", PORT)}"]',
            "INTERCEPT_TLS_DIR": str(self.tls),
        }
        log = open(self.tmp / f"{name}.log", "ab")  # noqa: SIM115 - owned by the process
        proc = subprocess.Popen(
            ["ip", "netns", "exec", NS[host], *argv],
            cwd=REPO,
            env=env,
            stdout=subprocess.PIPE if stdin else log,
            stderr=log,
            stdin=stdin,
        )
        self.procs.append(proc)
        return proc

    def count(self, kind: str, since: float, until: float | None = None) -> int:
        with self.lock:
            return sum(1 for t, k in self.events if k == kind and t >= since and (until is None or t < until))

    def first_after(self, kind: str, since: float) -> float | None:
        with self.lock:
            return next((t for t, k in self.events if k == kind and t >= since), None)


@pytest.fixture
def hosts(tmp_path: Path) -> Iterator[Hosts]:
    reason = _namespaces_permitted()
    if reason:
        print(f"\n*** MULTI-HOST TEST SKIPPED: {reason} ***", file=sys.stderr)
        pytest.skip(f"MULTI-HOST TEST NOT RUN: {reason}")
    created: list[str] = []
    h = Hosts(tmp_path, tmp_path / "tls")
    try:
        for ns in NS.values():
            _ip("netns", "add", ns)
            created.append(ns)
            _ip("-n", ns, "link", "set", "lo", "up")
        for host, (ifc, addr, sifc, saddr) in LINKS.items():
            _ip(
                "link",
                "add",
                ifc,
                "netns",
                NS[host],
                "type",
                "veth",
                "peer",
                "name",
                sifc,
                "netns",
                NS["srv"],
            )
            _ip("-n", NS[host], "addr", "add", f"{addr}/24", "dev", ifc)
            _ip("-n", NS["srv"], "addr", "add", f"{saddr}/24", "dev", sifc)
            _ip("-n", NS[host], "link", "set", ifc, "up")
            _ip("-n", NS["srv"], "link", "set", sifc, "up")
        routers = {
            "srv": [LINKS["cam"][3], LINKS["rob"][3], "127.0.0.1"],
            "cam": [LINKS["cam"][1], "127.0.0.1"],
            "rob": [LINKS["rob"][1], "127.0.0.1"],
        }
        make_certs(h.tls, "netns-site", IDENTITIES, routers)
        for host in NS:
            listen = [endpoint("127.0.0.1", PORT)]
            if host == "srv":
                listen += [endpoint(LINKS["cam"][3], PORT), endpoint(LINKS["rob"][3], PORT)]
            connect = [] if host == "srv" else [endpoint(LINKS[host][3], PORT)]
            cfg = router_config(IDENTITIES, list(NS), host, h.tls, listen, connect)
            path = write_json5(tmp_path / f"router-{host}.json5", cfg, host)
            h.run(
                host,
                f"router-{host}",
                [sys.executable, "-m", "services.cli", "router", "--config", str(path)],
            )
        for host in NS:
            wait_for(
                lambda host=host: (
                    "router listening" in (tmp_path / f"router-{host}.log").read_text(errors="replace")
                ),
                15.0,
                f"router of {host}",
            )
        yield h
    finally:
        for proc in reversed(h.procs):
            if proc.poll() is None:
                proc.terminate()
        for proc in h.procs:
            try:
                proc.wait(timeout=5)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait(timeout=5)
        for ns in created:
            subprocess.run(["ip", "netns", "del", ns], capture_output=True, timeout=10)


def _service_argv(name: str, instance: str, config: dict, tmp: Path) -> list[str]:
    path = tmp / f"{name}-{instance}.yaml"
    path.write_text(yaml.safe_dump(config), encoding="utf-8")
    return [sys.executable, "-m", "services.cli", "service", name, "--id", instance, "--config", str(path)]


def _cut_and_restore(h: Hosts, host: str, lost: str, kept: str) -> float:
    """Take `host`'s link down for CUT_S: `lost` traffic stops, `kept` does not; returns the resume time."""
    ifc = LINKS[host][0]
    _ip("-n", NS[host], "link", "set", ifc, "down")
    t_down = time.monotonic()
    time.sleep(CUT_S)
    window = (t_down + 1.0, time.monotonic())
    assert h.count(lost, *window) == 0, f"{lost} kept arriving with the {host} link down: the cut did nothing"
    assert h.count(kept, *window) > 0, f"{kept} stopped too when only the {host} link was down"
    _ip("-n", NS[host], "link", "set", ifc, "up")
    t_up = time.monotonic()
    wait_for(
        lambda: h.first_after(lost, t_up), RESUME_S, f"{lost} within {RESUME_S} s of restoring {host}'s link"
    )
    resumed = h.first_after(lost, t_up) - t_up
    print(f"{host} link restored: {lost} resumed after {resumed:.2f} s")
    return resumed


def test_services_on_three_hosts_resume_after_a_link_is_cut_and_restored(hosts: Hosts) -> None:
    h, tmp = hosts, hosts.tmp
    cam_cfg = {"source": str(CLIP), "max_rate_hz": 10.0, "jpeg": True, "loop_files": True}
    h.run("cam", "camera-cam0", _service_argv("camera", "cam0", cam_cfg, tmp))
    h.run("rob", "sim", [sys.executable, "-m", "services.cli", "sim", "--world", "paper", "--no-cameras"])
    bridge_cfg = {"port": "socket://127.0.0.1:8101", "model": "p3dx"}
    h.run("rob", "bridge-r1", _service_argv("bridge", "r1", bridge_cfg, tmp))
    probe = h.run(
        "srv",
        "probe",
        [
            sys.executable,
            "-m",
            "tests.deploy.netns_probe",
            "--connect",
            endpoint("127.0.0.1", PORT),
            "--tls-dir",
            str(h.tls),
        ],
        stdin=subprocess.PIPE,
    )

    def read() -> None:
        assert probe.stdout is not None
        for raw in probe.stdout:
            kind = raw.decode(errors="replace").split(" ", 1)[0].strip()
            with h.lock:
                h.events.append((time.monotonic(), kind))

    threading.Thread(target=read, daemon=True).start()
    t0 = time.monotonic()
    wait_for(lambda: h.count("frame", t0) and h.count("odom", t0), 60.0, "frames and odometry at the server")
    resumed = [_cut_and_restore(h, "cam", "frame", "odom"), _cut_and_restore(h, "rob", "odom", "frame")]
    assert max(resumed) < RESUME_S
