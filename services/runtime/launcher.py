"""`intercept up MANIFEST`: start a deployment's processes, prefix their logs, restart crashes, stop all.

A manifest (YAML, see deploy/sim.yaml) names the bus and a list of processes. Each process is either an
`intercept` sub-command (`run: [router, ...]`) or a service instance (`service: bridge`, `id: r1`,
`config: {...}` inline or `config_file: path`). Processes start in order, each in its own process group.
"""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Literal

import yaml
from pydantic import BaseModel, ConfigDict, Field, model_validator

from services.runtime.config import BusConfig

REPO_DIR = Path(__file__).resolve().parents[2]
STOP_GRACE_S = 3.0
BACKOFF_INITIAL_S = 0.5
BACKOFF_MAX_S = 10.0
HEALTHY_AFTER_S = 30.0


class ProcessSpec(BaseModel):
    """One process of a deployment."""

    model_config = ConfigDict(extra="forbid")

    name: str = Field(pattern=r"^[A-Za-z0-9_\-]+$")
    run: list[str] | None = None
    service: str | None = None
    id: str | None = None
    config: dict | None = None
    config_file: str | None = None
    restart: Literal["on-failure", "always", "never"] = "on-failure"
    announce: str | None = Field(default=None, description="a line printed once started, e.g. a URL")
    env: dict[str, str] = Field(default_factory=dict)

    @model_validator(mode="after")
    def _one_kind(self) -> ProcessSpec:
        if (self.run is None) == (self.service is None):
            raise ValueError(f"process {self.name!r}: give exactly one of `run` or `service`")
        if self.service is not None and not self.id:
            raise ValueError(f"process {self.name!r}: a service needs an `id`")
        return self


class BusSpec(BaseModel):
    """The bus every process of the deployment joins."""

    model_config = ConfigDict(extra="forbid")

    connect: list[str] = Field(default_factory=lambda: ["tcp/127.0.0.1:7447"])
    prefix: str = "intercept"
    zenoh_config: str | None = None
    #: Certificates from `intercept deploy certs`: every service connects with mutual TLS as `<service>-<id>`.
    tls_dir: str | None = None


class Manifest(BaseModel):
    """A deployment (or one host's part of it)."""

    model_config = ConfigDict(extra="forbid")

    name: str
    bus: BusSpec = BusSpec()
    processes: list[ProcessSpec] = Field(min_length=1)


def load_manifest(path: str | Path) -> Manifest:
    """Read a manifest file."""
    with open(path, encoding="utf-8") as f:
        return Manifest.model_validate(yaml.safe_load(f))


class _Child:
    def __init__(self, spec: ProcessSpec, argv: list[str], env: dict[str, str], out_lock: threading.Lock):
        self.spec, self.argv, self.env, self.out_lock = spec, argv, env, out_lock
        self.proc: subprocess.Popen | None = None
        self.started_at = 0.0
        self.backoff_s = BACKOFF_INITIAL_S
        self.next_start = 0.0
        self.restarts = 0
        self.finished = False

    def start(self) -> None:
        self.proc = subprocess.Popen(
            self.argv,
            cwd=REPO_DIR,
            env=self.env,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            stdin=subprocess.DEVNULL,
            start_new_session=True,
        )
        self.started_at = time.monotonic()
        threading.Thread(target=self._pump, args=(self.proc,), daemon=True).start()
        if self.spec.announce:
            self.say(self.spec.announce)

    def _pump(self, proc: subprocess.Popen) -> None:
        assert proc.stdout is not None
        for raw in proc.stdout:
            self.say(raw.decode("utf-8", "replace").rstrip())

    def say(self, line: str) -> None:
        with self.out_lock:
            print(f"{self.spec.name:>14} | {line}", flush=True)

    def signal(self, sig: int) -> None:
        if self.proc is not None and self.proc.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(self.proc.pid, sig)


class Launcher:
    """Runs a manifest's processes until stopped."""

    def __init__(self, manifest: Manifest, run_dir: Path | None = None):
        """`run_dir` holds the inline services' config files; by default a directory of this launcher's own
        (removed when it stops): two deployments of one manifest name must not restart each other's."""
        self.manifest = manifest
        self._own_dir = (
            tempfile.TemporaryDirectory(prefix=f"intercept-up-{manifest.name}-") if run_dir is None else None
        )
        self.run_dir = Path(self._own_dir.name) if self._own_dir is not None else run_dir
        self.stopping = threading.Event()
        self._out_lock = threading.Lock()
        bus = BusConfig(
            zenoh_connect=manifest.bus.connect,
            prefix=manifest.bus.prefix,
            zenoh_config=Path(manifest.bus.zenoh_config) if manifest.bus.zenoh_config else None,
            tls_dir=Path(manifest.bus.tls_dir) if manifest.bus.tls_dir else None,
        )
        base_env = {**os.environ, **bus.child_env(), "PYTHONUNBUFFERED": "1"}
        self.children = [
            _Child(spec, self._argv(spec), {**base_env, **spec.env}, self._out_lock)
            for spec in manifest.processes
        ]

    def _argv(self, spec: ProcessSpec) -> list[str]:
        base = [sys.executable, "-m", "services.cli"]
        if spec.run is not None:
            return base + spec.run
        argv = base + ["service", spec.service or "", "--id", spec.id or ""]
        if spec.config_file:
            argv += ["--config", spec.config_file]
        elif spec.config is not None:
            self.run_dir.mkdir(parents=True, exist_ok=True)
            path = self.run_dir / f"{spec.name}.yaml"
            path.write_text(yaml.safe_dump(spec.config, sort_keys=False), encoding="utf-8")
            argv += ["--config", str(path)]
        return argv

    def run(self) -> int:
        """Start everything and supervise until SIGINT/SIGTERM; returns 0 after a clean stop."""
        signal.signal(signal.SIGINT, lambda *_: self.stopping.set())
        signal.signal(signal.SIGTERM, lambda *_: self.stopping.set())
        self._say(f"deployment {self.manifest.name!r}: {len(self.children)} processes; Ctrl-C stops all")
        for child in self.children:
            child.start()
            time.sleep(0.2)  # the router first; services retry their connection anyway
        try:
            while not self.stopping.wait(0.2):
                self._supervise()
            self._stop_all()
        finally:
            if self._own_dir is not None:
                self._own_dir.cleanup()
        return 0

    def _supervise(self) -> None:
        now = time.monotonic()
        for child in self.children:
            if child.finished or child.proc is None:
                if not child.finished and now >= child.next_start and child.next_start > 0:
                    child.restarts += 1
                    child.say(f"restarting (restart #{child.restarts})")
                    child.start()
                    child.next_start = 0.0
                continue
            code = child.proc.poll()
            if code is None:
                if now - child.started_at > HEALTHY_AFTER_S:
                    child.backoff_s = BACKOFF_INITIAL_S
                continue
            restart = child.spec.restart == "always" or (child.spec.restart == "on-failure" and code != 0)
            if not restart:
                child.say(f"exited with code {code}")
                child.finished = True
                child.proc = None
                continue
            child.say(f"exited with code {code}; restarting in {child.backoff_s:.1f} s")
            child.proc = None
            child.next_start = now + child.backoff_s
            child.backoff_s = min(child.backoff_s * 2, BACKOFF_MAX_S)

    def _stop_all(self) -> None:
        self._say("stopping all processes")
        for child in reversed(self.children):
            child.signal(signal.SIGTERM)
        deadline = time.monotonic() + STOP_GRACE_S
        for child in self.children:
            if child.proc is None:
                continue
            try:
                child.proc.wait(timeout=max(0.05, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                child.say("did not stop in time: killing")
                child.signal(signal.SIGKILL)
                child.proc.wait(timeout=1.0)
        self._say("all stopped")

    def _say(self, line: str) -> None:
        with self._out_lock:
            print(f"{'up':>14} | {line}", flush=True)


def run_manifest(path: str | Path) -> int:
    """`intercept up`: run the manifest at `path`."""
    return Launcher(load_manifest(path)).run()
