"""Shared fixtures: a real zenoh router on a free loopback port, a bus session, real service processes.

Every address is 127.0.0.1; every port is picked free at run time; every wait has a timeout.
"""

from __future__ import annotations

import signal
import subprocess
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import pytest
import yaml

from services.runtime import Bus, BusConfig
from tests.support import REPO, _port_open, child_env, free_port_number, intercept_argv, wait_for


@dataclass
class RouterProcess:
    """A zenoh router process on 127.0.0.1."""

    port: int
    log_path: Path
    proc: subprocess.Popen | None = None

    @property
    def endpoint(self) -> str:
        return f"tcp/127.0.0.1:{self.port}"

    @property
    def env(self) -> dict[str, str]:
        return child_env(self.endpoint)

    def start(self) -> None:
        log = open(self.log_path, "ab")  # noqa: SIM115 - owned by the process
        self.proc = subprocess.Popen(
            intercept_argv("router", "--listen", self.endpoint), cwd=REPO, stdout=log, stderr=log
        )
        wait_for(lambda: _port_open(self.port), 10.0, f"router on port {self.port}")

    def stop(self) -> None:
        if self.proc and self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(timeout=5)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(timeout=5)
        self.proc = None

    def restart(self) -> None:
        self.stop()
        self.start()


@pytest.fixture
def free_port() -> Callable[[], int]:
    """A function returning a free 127.0.0.1 TCP port."""
    return free_port_number


@pytest.fixture
def router(tmp_path: Path) -> Iterator[RouterProcess]:
    """A real zenoh router process on a free loopback port."""
    r = RouterProcess(port=free_port_number(), log_path=tmp_path / "router.log")
    r.start()
    yield r
    r.stop()


@pytest.fixture
def bus(router: RouterProcess) -> Iterator[Bus]:
    """A bus session for the test, connected to the test's router."""
    b = Bus(BusConfig(zenoh_connect=[router.endpoint]))
    yield b
    b.close()


@dataclass
class ServiceProcess:
    """A service instance running as its own process."""

    name: str
    instance_id: str
    proc: subprocess.Popen
    log_path: Path
    stopped: bool = field(default=False)

    def log(self) -> str:
        return self.log_path.read_text(errors="replace")

    def stop(self, timeout_s: float = 5.0) -> int:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(timeout=timeout_s)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(timeout=5)
        self.stopped = True
        return self.proc.returncode

    def kill(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait(timeout=5)
        self.stopped = True


@pytest.fixture
def start_service(router: RouterProcess, bus: Bus, tmp_path: Path) -> Iterator[Callable[..., ServiceProcess]]:
    """Start `intercept service NAME --id ID` (config as a dict) and wait until its liveliness shows."""
    started: list[ServiceProcess] = []

    def start(
        name: str,
        instance_id: str,
        config: dict | None = None,
        env: dict[str, str] | None = None,
        wait_alive_s: float = 20.0,
    ) -> ServiceProcess:
        argv = intercept_argv("service", name, "--id", instance_id)
        tag = f"{name.replace('.', '_')}-{instance_id}-{len(started)}"
        if config is not None:
            cfg = tmp_path / f"{tag}.yaml"
            cfg.write_text(yaml.safe_dump(config), encoding="utf-8")
            argv += ["--config", str(cfg)]
        log_path = tmp_path / f"{tag}.log"
        log = open(log_path, "ab")  # noqa: SIM115 - owned by the process
        proc = subprocess.Popen(argv, cwd=REPO, env=child_env(router.endpoint, env), stdout=log, stderr=log)
        service = getattr(__import__(name, fromlist=["SERVICE"]), "SERVICE", name) if "." in name else name
        sp = ServiceProcess(name, instance_id, proc, log_path)
        started.append(sp)

        def alive() -> bool:
            if proc.poll() is not None:
                pytest.fail(f"service {name} exited with {proc.returncode}:\n{sp.log()[-3000:]}")
            return bool(bus.alive(bus.keys.alive(service, instance_id), timeout_s=0.5))

        wait_for(alive, wait_alive_s, f"liveliness of {name}/{instance_id}", interval_s=0.1)
        return sp

    yield start
    for sp in started:
        if not sp.stopped:
            sp.stop()
