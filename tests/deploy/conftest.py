"""A secure site on loopback: a CA and certificates, a router with mutual TLS and default-deny access control."""

from __future__ import annotations

import subprocess
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest

from services.deploy.certs import make_certs
from services.deploy.site import router_config, write_json5
from services.runtime import Bus, BusConfig
from tests.support import REPO, _port_open, free_port_number, intercept_argv, wait_for

IDENTITIES = [
    "camera-cam0",
    "camera-cam1",
    "detector-cam0",
    "bridge-r1",
    "localizer-r1",
    "navigator-r1",
    "mapstore-main",
    "console-main",
    "alarm-siren1",
    "recorder-main",
]


@dataclass
class SecureRouter:
    """A router process with TLS + mTLS + access control on 127.0.0.1."""

    port: int
    tls_dir: Path
    proc: subprocess.Popen
    log_path: Path

    @property
    def endpoint(self) -> str:
        return f"tls/127.0.0.1:{self.port}"

    def bus_config(self, identity: str) -> BusConfig:
        return BusConfig(zenoh_connect=[self.endpoint], tls_dir=self.tls_dir, identity=identity)


def start_router(config_path: Path, port: int, log_path: Path) -> subprocess.Popen:
    """`intercept router --config FILE` as a process; waits for its port."""
    log = open(log_path, "ab")  # noqa: SIM115 - owned by the process
    proc = subprocess.Popen(
        intercept_argv("router", "--config", str(config_path)), cwd=REPO, stdout=log, stderr=log
    )
    wait_for(lambda: proc.poll() is not None or _port_open(port), 15.0, f"secure router on port {port}")
    if proc.poll() is not None:
        pytest.fail(f"router exited with {proc.returncode}:\n{log_path.read_text()[-2000:]}")
    return proc


def stop(proc: subprocess.Popen) -> None:
    """Terminate a process we started (kill after 5 s)."""
    if proc.poll() is None:
        proc.terminate()
        try:
            proc.wait(timeout=5)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout=5)


@pytest.fixture(scope="module")
def secure_router(tmp_path_factory: pytest.TempPathFactory) -> Iterator[SecureRouter]:
    """One secure router for a module's tests (certificates made with the deploy tooling)."""
    d = tmp_path_factory.mktemp("site")
    tls = d / "tls"
    make_certs(tls, "test-site", IDENTITIES, {"local": ["127.0.0.1", "localhost"]})
    port = free_port_number()
    cfg = router_config(IDENTITIES, ["local"], "local", tls, listen=[f"tls/127.0.0.1:{port}"], connect=[])
    path = write_json5(d / "router-local.json5", cfg, "test router")
    proc = start_router(path, port, d / "router.log")
    yield SecureRouter(port, tls, proc, d / "router.log")
    stop(proc)


@pytest.fixture
def session(secure_router: SecureRouter) -> Iterator[Callable[[str], Bus]]:
    """Open a bus session as an identity (closed at teardown)."""
    opened: list[Bus] = []

    def open_as(identity: str) -> Bus:
        bus = Bus(secure_router.bus_config(identity), open_timeout_s=5.0)
        opened.append(bus)
        return bus

    yield open_as
    for bus in opened:
        bus.close()


_PUBLISHERS: dict[tuple[int, str], object] = {}


def send(bus: Bus, key: str, message, kind: str = "data") -> None:
    """Publish as a service does: through a declared publisher (it sends only while it knows of a matching
    subscriber, so a rule that hides subscriptions from publishers shows up here)."""
    pub = _PUBLISHERS.get((id(bus), key))
    if pub is None:
        pub = _PUBLISHERS[(id(bus), key)] = bus.publisher(key, type(message), kind)  # type: ignore[arg-type]
    pub.put(message)


def send_both_ways(bus: Bus, key: str, message, kind: str = "data") -> None:
    """An unauthorized attempt: through a declared publisher and as a plain put."""
    send(bus, key, message, kind)
    bus.put(key, message, kind)  # type: ignore[arg-type]
