"""`intercept up` on a secure bus: the manifest's `bus.tls_dir` gives every service its own certificate; a
service killed with SIGKILL is restarted by the launcher and rejoins under its identity."""

from __future__ import annotations

import os
import signal
import subprocess
import time
from pathlib import Path

import yaml

from schemas.messages import Health
from services.deploy.certs import make_certs
from services.deploy.site import router_config, write_json5
from services.runtime import Bus, BusConfig
from tests.deploy.conftest import stop
from tests.support import PAPER_MAP, REPO, free_port_number, intercept_argv, wait_for

IDENTITIES = ["localizer-r1", "console-main"]


def test_launcher_runs_services_under_their_identities_and_restarts_a_killed_one(tmp_path: Path) -> None:
    tls = tmp_path / "tls"
    make_certs(tls, "up-site", IDENTITIES, {"local": ["127.0.0.1"]})
    port = free_port_number()
    endpoint = f"tls/127.0.0.1:{port}"
    router_cfg = write_json5(
        tmp_path / "router.json5", router_config(IDENTITIES, ["local"], "local", tls, [endpoint], []), "test"
    )
    manifest = {
        "name": f"secure-up-{os.getpid()}",
        "bus": {"connect": [endpoint], "tls_dir": str(tls)},
        "processes": [
            {"name": "router", "run": ["router", "--config", str(router_cfg)], "restart": "always"},
            {
                "name": "localizer-r1",
                "service": "localizer",
                "id": "r1",
                "config": {"map_file": PAPER_MAP, "model": "p3dx"},
            },
        ],
    }
    path = tmp_path / "manifest.yaml"
    path.write_text(yaml.safe_dump(manifest), encoding="utf-8")
    log = open(tmp_path / "up.log", "ab")  # noqa: SIM115 - owned by the process
    up = subprocess.Popen(intercept_argv("up", str(path)), cwd=REPO, stdout=log, stderr=log)
    console = None
    try:
        console = Bus(
            BusConfig(zenoh_connect=[endpoint], tls_dir=tls, identity="console-main"), open_timeout_s=20
        )
        pids: list[int] = []
        console.subscribe(console.keys.health("localizer", "r1"), Health, lambda m, _k: pids.append(m.pid))
        wait_for(lambda: pids, 40.0, "the localizer's health through the secure router")
        first = pids[-1]
        os.kill(first, signal.SIGKILL)
        t_kill = time.monotonic()
        wait_for(lambda: pids and pids[-1] != first, 40.0, "the restarted localizer's health")
        print(f"localizer back {time.monotonic() - t_kill:.1f} s after SIGKILL")
        text = (tmp_path / "up.log").read_text(errors="replace")
        assert "secure mode: mutual TLS as localizer-r1" in text
        assert "restarting" in text
    finally:
        if console is not None:
            console.close()
        stop(up)
