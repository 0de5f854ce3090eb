"""The launcher's processes as /proc shows them."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

from services.deploy.procs import launched, process_name, usage


def test_a_launchers_children_are_named_and_measured() -> None:
    assert (
        process_name(["py", "-m", "services.cli", "service", "detector", "--id", "cam2"]) == "detector-cam2"
    )
    assert process_name(["py", "-m", "services.cli", "router", "--config", "r.json5"]) == "router"
    code = "import subprocess, sys, time; subprocess.Popen([sys.executable, '-c', 'import time; time.sleep(30)']); time.sleep(30)"
    parent = subprocess.Popen([sys.executable, "-c", code])
    try:
        deadline = time.monotonic() + 10
        while not launched(parent.pid) and time.monotonic() < deadline:
            time.sleep(0.05)
        children = launched(parent.pid)
        assert len(children) == 1
        rss_mb, cpu_s = usage(next(iter(children.values())))
        assert 1 < rss_mb < 500 and cpu_s >= 0
    finally:
        for pid in launched(parent.pid).values():
            os.kill(pid, signal.SIGKILL)
        parent.kill()
        parent.wait(timeout=5)
    assert usage(parent.pid) is None
