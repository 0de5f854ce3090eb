"""`intercept up MANIFEST`: start a deployment's processes, prefix their logs, restart crashes, stop all.

A manifest (YAML, see deploy/sim.yaml) names the bus and a list of processes. Each process is either an
`intercept` sub-command (`run: [router, ...]`) or a service instance (`service: bridge`, `id: r1`,
`config: {...}` inline or `config_file: path`). Processes start in order, each in its own process group.

Before anything starts, the manifest and every service config in it are checked as `intercept config check`
checks them; a problem refuses the whole start. A service that exits 2 and whose settings no longer pass
the same check (its config file deleted or broken under it) is not restarted: it is marked failed with its
last line, and a `service_failed` event is raised on the bus; the other processes keep running.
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
from services.runtime.errors import USER_ERROR_EXIT, UserError

REPO_DIR = Path(__file__).resolve().parents[2]
STOP_GRACE_S = 3.0
BACKOFF_INITIAL_S = 0.5
BACKOFF_MAX_S = 10.0
HEALTHY_AFTER_S = 30.0
EVENT_OPEN_TIMEOUT_S = 5.0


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
    """Read a manifest file; raises UserError (one line per problem, naming the file and the field)."""
    from services.runtime.settings_check import load_model_file

    return load_model_file(path, Manifest, "manifest field")


class _Child:
    def __init__(self, spec: ProcessSpec, argv: list[str], env: dict[str, str], out_lock: threading.Lock):
        self.spec, self.argv, self.env, self.out_lock = spec, argv, env, out_lock
        self.proc: subprocess.Popen | None = None
        self.started_at = 0.0
        self.backoff_s = BACKOFF_INITIAL_S
        self.next_start = 0.0
        self.restarts = 0
        self.finished = False
        self.failed: str | None = None  # why it is not restarted: its settings do not pass any more
        self.last_line = ""
        self._pump_thread: threading.Thread | None = None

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
        self._pump_thread = threading.Thread(target=self._pump, args=(self.proc,), daemon=True)
        self._pump_thread.start()
        if self.spec.announce:
            self.say(self.spec.announce)

    def _pump(self, proc: subprocess.Popen) -> None:
        assert proc.stdout is not None
        for raw in proc.stdout:
            line = raw.decode("utf-8", "replace").rstrip()
            if line.strip():
                self.last_line = line
            self.say(line)

    def drain(self, timeout_s: float = 1.0) -> None:
        """Wait (a little) for the exited process's last output lines to be read."""
        if self._pump_thread is not None:
            self._pump_thread.join(timeout=timeout_s)

    def config_path(self) -> str | None:
        """The settings file the service reads (`--config`), if any."""
        return self.argv[self.argv.index("--config") + 1] if "--config" in self.argv else None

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
        self._event_threads: list[threading.Thread] = []
        self._own_dir = (
            tempfile.TemporaryDirectory(prefix=f"intercept-up-{manifest.name}-") if run_dir is None else None
        )
        self.run_dir = Path(self._own_dir.name) if self._own_dir is not None else run_dir
        self.stopping = threading.Event()
        self._out_lock = threading.Lock()
        bus = BusConfig.from_env(
            zenoh_connect=manifest.bus.connect,
            prefix=manifest.bus.prefix,
            zenoh_config=Path(manifest.bus.zenoh_config) if manifest.bus.zenoh_config else None,
            tls_dir=Path(manifest.bus.tls_dir) if manifest.bus.tls_dir else None,
        )
        self.bus_config = bus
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
            for thread in self._event_threads:
                thread.join(timeout=EVENT_OPEN_TIMEOUT_S + 1.0)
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
            if code == USER_ERROR_EXIT and child.spec.service is not None:
                child.drain()
                problems = settings_problems(child.spec, child.config_path(), child.env)
                if problems:
                    self._fail(child, child.last_line or problems[-1])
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

    def _fail(self, child: _Child, reason: str) -> None:
        """Mark a service failed (not restarted) and raise a `service_failed` event for it."""
        child.failed = reason
        child.finished = True
        child.proc = None
        child.say(f"failed: {reason} -- not restarted: fix its settings, then restart the deployment")
        thread = threading.Thread(target=self._raise_failed_event, args=(child,), daemon=True)
        thread.start()
        self._event_threads.append(thread)

    def _raise_failed_event(self, child: _Child) -> None:
        """Publish the event under the service's own identity (which may publish events), on a session of
        its own: the launcher keeps none."""
        from schemas.messages import Event, EventKind
        from services.runtime.bus import Bus, BusError

        spec = child.spec
        service = service_name(spec)
        event = Event(
            stamp_ns=time.time_ns(),
            kind=EventKind.SERVICE_FAILED,
            severity="alarm",
            service=service,
            instance_id=spec.id or spec.name,
            text=f"{spec.name}: {child.failed}"[:1024],
        )
        config = self.bus_config.with_identity(f"{service}-{spec.id}")
        try:
            with Bus(config, open_timeout_s=EVENT_OPEN_TIMEOUT_S) as bus:
                bus.put(bus.keys.event(EventKind.SERVICE_FAILED.value), event, kind="command")
                time.sleep(0.3)  # let the session flush before it closes
        except (BusError, UserError) as exc:
            child.say(f"could not raise the service_failed event: {exc}")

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


def service_name(spec: ProcessSpec) -> str:
    """The name a service process runs under (its adapter's SERVICE; `relay` for a module path's)."""
    from services.runtime.service import load_adapter

    try:
        return getattr(load_adapter(spec.service or ""), "SERVICE", spec.service or spec.name)
    except UserError:
        return spec.service or spec.name


def settings_problems(spec: ProcessSpec, config_path: str | None, env: dict[str, str]) -> list[str]:
    """What is wrong with the settings a service process would start with now: its settings file
    (`config_path`, relative to the repository, where the launcher runs its processes) under the environment
    `env`; [] when they pass."""
    from services.runtime.service import load_adapter
    from services.runtime.settings_check import SettingsProblem, environment, load_checked

    try:
        adapter = load_adapter(spec.service or "")
    except UserError as exc:
        return exc.lines
    except ImportError as exc:  # e.g. an extra removed since the start
        return [f"cannot import the service: {exc}"]
    path = None if config_path is None else Path(config_path)
    if path is not None and not path.is_absolute():
        path = REPO_DIR / path
    try:
        with environment(env):
            load_checked(adapter.Settings, service_name(spec), path, base_dir=REPO_DIR)
    except SettingsProblem as exc:
        return exc.lines
    return []


def run_manifest(path: str | Path) -> int:
    """`intercept up`: check the manifest at `path` and every service config in it (the checks of
    `intercept config check`), then run it. A problem raises UserError, one line each, before anything
    starts."""
    from services.runtime.config_cli import check_manifest

    problems, _checked = check_manifest(Path(path))
    if problems:
        raise UserError(problems)
    return Launcher(load_manifest(path)).run()
