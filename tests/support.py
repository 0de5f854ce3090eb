"""Plain helpers for tests (fixtures are in conftest.py)."""

from __future__ import annotations

import contextlib
import ctypes
import os
import platform
import socket
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path

import pytest

from services.runtime import BusConfig
from services.runtime.net import free_tcp_port, wait_for_port

REPO = Path(__file__).resolve().parents[1]
SHARED_DATA = REPO.parent / "shared" / "data"
#: The simulator's paper world's prior map, and a localizer's required settings on it as environment variables.
PAPER_MAP = str(REPO / "sim" / "worlds" / "paper.map.yaml")
LOCALIZER_ENV = {"INTERCEPT_LOCALIZER_MAP_FILE": PAPER_MAP, "INTERCEPT_LOCALIZER_MODEL": "p3dx"}


def free_port_number() -> int:
    """A TCP port on 127.0.0.1 that was free a moment ago."""
    return free_tcp_port()


def free_port_base(count: int, attempts: int = 50) -> int:
    """The first of `count` consecutive TCP ports on 127.0.0.1 that were free a moment ago (all bound together
    to check), for a `--port-base` whose robots take base, base + 1, ..."""
    for _ in range(attempts):
        with contextlib.ExitStack() as held:
            first = held.enter_context(socket.socket(socket.AF_INET, socket.SOCK_STREAM))
            first.bind(("127.0.0.1", 0))
            base = first.getsockname()[1]
            try:
                for port in range(base + 1, base + count):
                    held.enter_context(socket.socket(socket.AF_INET, socket.SOCK_STREAM)).bind(
                        ("127.0.0.1", port)
                    )
            except OSError:  # taken, or past 65535
                continue
        return base
    raise RuntimeError(f"no {count} consecutive free ports on 127.0.0.1 in {attempts} tries")


def wait_for(
    predicate: Callable[[], object], timeout_s: float, what: str | Callable[[], str], interval_s: float = 0.05
) -> object:
    """Poll `predicate` until it returns something truthy; fail the test after `timeout_s`, saying `what`
    was awaited (a callable is asked at that moment: it can tell what the system was doing instead)."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        value = predicate()
        if value:
            return value
        time.sleep(interval_s)
    pytest.fail(f"timed out after {timeout_s:.1f} s waiting for {what() if callable(what) else what}")


def _port_open(port: int) -> bool:
    return wait_for_port(port, 0.0)


def child_env(endpoint: str, extra: dict[str, str] | None = None) -> dict[str, str]:
    """Environment for a child process on the test's bus."""
    bus = BusConfig(zenoh_connect=[endpoint])
    return {**os.environ, **bus.child_env(), "PYTHONUNBUFFERED": "1", **(extra or {})}


def intercept_argv(*args: str) -> list[str]:
    """argv that runs `intercept ARGS` with this interpreter, from the repo."""
    return [sys.executable, "-m", "services.cli", *args]


class Inbox:
    """Messages a subscription delivered (on zenoh's thread), kept for the test to read: pass it as a handler."""

    def __init__(self) -> None:
        self.items: list = []
        self.lock = threading.Lock()

    def __call__(self, msg: object, _key: str) -> None:
        with self.lock:
            self.items.append(msg)

    def all(self) -> list:
        """A copy of everything received so far."""
        with self.lock:
            return list(self.items)

    def has(self, predicate: Callable[[object], bool]) -> bool:
        """Whether any message received so far satisfies `predicate`."""
        return any(predicate(m) for m in self.all())

    def __len__(self) -> int:
        with self.lock:
            return len(self.items)


SYS_TGKILL = {"x86_64": 234, "aarch64": 131}.get(platform.machine())  # Linux syscall numbers


def signal_other_thread(pid: int, sig: int) -> None:
    """Deliver `sig` to one of process `pid`'s threads other than its main thread (tgkill): what a signal that
    lands while the main thread is busy looks like."""
    assert SYS_TGKILL is not None, f"tgkill syscall number unknown on {platform.machine()}"
    worker = max(int(tid) for tid in os.listdir(f"/proc/{pid}/task") if int(tid) != pid)
    libc = ctypes.CDLL(None, use_errno=True)
    assert libc.syscall(SYS_TGKILL, pid, worker, sig) == 0, os.strerror(ctypes.get_errno())
