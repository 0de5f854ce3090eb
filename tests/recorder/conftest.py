"""A live recording shared by the round-trip and independent-reader tests: `intercept record` (a real
process) on a real router, fed deployment-like traffic from this test process."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest

from services.recorder.traffic import TrafficPublisher, schedule
from services.runtime import Bus, BusConfig
from tests.conftest import RouterProcess
from tests.support import REPO, child_env, free_port_number, intercept_argv, wait_for

#: Seconds of live traffic in the round trip (CI default 5; the acceptance run uses 20).
ROUNDTRIP_S = float(os.environ.get("INTERCEPT_RECORDER_ROUNDTRIP_S", "5"))
ATTACHMENTS = (REPO / "deploy" / "robots" / "p3dx.yaml", REPO / "sim" / "worlds" / "paper.map.yaml")


@dataclass
class Recorded:
    """What a live recording produced, and what was sent to it."""

    files: list[Path]
    summary: dict
    sent: list[tuple[str, bytes]]
    publisher_late_ns: list[int]
    stderr: str


@pytest.fixture(scope="session")
def recorded(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Recorded]:
    """Record ROUNDTRIP_S s of 2 cameras (15 fps JPEG) and 2 robots (odom, sonar, pose at 10 Hz) + events."""
    tmp = tmp_path_factory.mktemp("recorded")
    router = RouterProcess(port=free_port_number(), log_path=tmp / "router.log")
    router.start()
    bus = Bus(BusConfig(zenoh_connect=[router.endpoint]))
    err_path = tmp / "record.err"
    argv = intercept_argv("record", "--out", str(tmp / "out"), "--json", "--attach", *map(str, ATTACHMENTS))
    with open(err_path, "wb") as err:
        proc = subprocess.Popen(
            argv, cwd=REPO, env=child_env(router.endpoint), stdout=subprocess.PIPE, stderr=err
        )
    try:
        alive = bus.keys.alive("recorder", f"record-{proc.pid}")
        wait_for(lambda: proc.poll() is None and bus.alive(alive, 0.5), 20.0, "the recorder's liveliness")
        items = schedule(bus.keys, ROUNDTRIP_S, time.time_ns(), cams=2, robots=2)
        traffic = TrafficPublisher(bus, items)
        traffic.start()
        traffic.join(ROUNDTRIP_S + 20.0)
        time.sleep(0.5)  # the last samples are on their way
        proc.send_signal(signal.SIGINT)
        out, _ = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(5)
        bus.close()
        router.stop()
    stderr = err_path.read_text(errors="replace")
    assert proc.returncode == 0, stderr[-3000:]
    summary = json.loads(out)
    yield Recorded([Path(f) for f in summary["files"]], summary, traffic.sent, traffic.late_ns, stderr)
