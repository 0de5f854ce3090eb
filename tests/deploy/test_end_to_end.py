"""Certificates and router config made by `intercept deploy`, a real secure router and real processes:
a service joins under its own identity; the CLI submits targets as an alarm, but not as a camera."""

from __future__ import annotations

import subprocess
import time

from schemas.messages import Health, Target
from services.runtime import Bus, BusConfig
from tests.deploy.conftest import start_router, stop
from tests.support import LOCALIZER_ENV, REPO, child_env, free_port_number, intercept_argv, wait_for

IDENTITIES = "localizer-r1,navigator-r1,console-main,alarm-siren1,camera-cam0"


def _run(*args: str) -> str:
    proc = subprocess.run(intercept_argv(*args), cwd=REPO, capture_output=True, timeout=60)
    assert proc.returncode == 0, proc.stderr.decode()[-2000:]
    return proc.stdout.decode()


def test_certificates_from_intercept_deploy_work_end_to_end(tmp_path) -> None:
    tls = tmp_path / "tls"
    out = _run(
        "deploy",
        "certs",
        "--out",
        str(tls),
        "--ca-name",
        "e2e-site",
        "--identities",
        IDENTITIES,
        "--router",
        "local=127.0.0.1",
    )
    assert "router-local" in out and (tls / "ca.crt").is_file()
    port = free_port_number()
    endpoint = f"tls/127.0.0.1:{port}"
    cfg = tmp_path / "router-local.json5"
    _run(
        "deploy",
        "router-config",
        "--out",
        str(cfg),
        "--host",
        "local",
        "--identities",
        IDENTITIES,
        "--listen",
        endpoint,
        "--tls-dir",
        str(tls),
    )
    router = start_router(cfg, port, tmp_path / "router.log")
    env = child_env(endpoint, {"INTERCEPT_TLS_DIR": str(tls), **LOCALIZER_ENV})
    log = open(tmp_path / "localizer.log", "ab")  # noqa: SIM115 - owned by the process
    service = subprocess.Popen(
        intercept_argv("service", "localizer", "--id", "r1"), cwd=REPO, env=env, stdout=log, stderr=log
    )
    console = Bus(
        BusConfig(zenoh_connect=[endpoint], tls_dir=tls, identity="console-main"), open_timeout_s=5.0
    )
    navigator = Bus(
        BusConfig(zenoh_connect=[endpoint], tls_dir=tls, identity="navigator-r1"), open_timeout_s=5.0
    )
    try:
        health: list[Health] = []
        console.subscribe(console.keys.health("localizer", "r1"), Health, lambda m, _k: health.append(m))
        wait_for(
            lambda: console.alive(console.keys.alive("localizer", "r1"), 0.5), 30.0, "the localizer's token"
        )
        wait_for(lambda: health, 10.0, "the localizer's health at the console")
        text = (tmp_path / "localizer.log").read_text()
        assert "secure mode: mutual TLS as localizer-r1" in text, text[-2000:]

        targets: list[Target] = []
        navigator.subscribe(navigator.keys.target("*"), Target, lambda m, _k: targets.append(m))
        time.sleep(0.3)

        def send_as(identity: str, target_id: str) -> subprocess.CompletedProcess:
            return subprocess.run(
                intercept_argv(
                    "target", "--cam", "cam0", "--pixel", "5", "6", "--source", "alarm", "--id", target_id
                ),
                cwd=REPO,
                env={**env, "INTERCEPT_IDENTITY": identity},
                capture_output=True,
                timeout=60,
            )

        assert send_as("camera-cam0", "from-camera").returncode == 0
        wait_for(
            lambda: (
                send_as("alarm-siren1", "from-alarm").returncode == 0
                and any(t.target_id == "from-alarm" for t in targets)
            ),
            20.0,
            "the alarm's target",
        )
        time.sleep(0.3)
        assert not any(t.target_id == "from-camera" for t in targets), "a camera's CLI target arrived"
    finally:
        console.close()
        navigator.close()
        stop(service)
        stop(router)
