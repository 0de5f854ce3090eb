"""`intercept up`: starts a manifest, restarts a crashed process, and Ctrl-C leaves nothing behind."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import time
from pathlib import Path

import yaml

from services.runtime import Bus, BusConfig
from services.runtime.launcher import Launcher, Manifest, load_manifest
from tests.support import REPO, _port_open, child_env, free_port_number, intercept_argv, wait_for


def _descendants(pid: int) -> set[int]:
    children: dict[int, list[int]] = {}
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            stat = (entry / "stat").read_text()
        except OSError:
            continue
        ppid = int(stat.rsplit(")", 1)[1].split()[1])
        children.setdefault(ppid, []).append(int(entry.name))
    found, todo = set(), [pid]
    while todo:
        for child in children.get(todo.pop(), []):
            if child not in found:
                found.add(child)
                todo.append(child)
    return found


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    stat = Path(f"/proc/{pid}/stat")
    return stat.exists() and stat.read_text().rsplit(")", 1)[1].split()[0] != "Z"


def _write_manifest(tmp_path: Path, port: int) -> Path:
    manifest = {
        "name": "test-up",
        "bus": {"connect": [f"tcp/127.0.0.1:{port}"]},
        "processes": [
            {"name": "router", "run": ["router", "--listen", f"tcp/127.0.0.1:{port}"]},
            {
                "name": "relay",
                "service": "tests.runtime.relay_adapter",
                "id": "up1",
                "config": {"in_robot": "x"},
            },
        ],
    }
    path = tmp_path / "manifest.yaml"
    path.write_text(yaml.safe_dump(manifest))
    return path


def test_up_restarts_a_killed_service_and_ctrl_c_leaves_no_process_behind(tmp_path):
    port = free_port_number()
    manifest = _write_manifest(tmp_path, port)
    log = open(tmp_path / "up.log", "wb")  # noqa: SIM115 - closed below
    up = subprocess.Popen(intercept_argv("up", str(manifest)), cwd=REPO, stdout=log, stderr=subprocess.STDOUT)
    try:
        bus = Bus(BusConfig(zenoh_connect=[f"tcp/127.0.0.1:{port}"]), open_timeout_s=15)
        try:
            alive_key = bus.keys.alive("relay", "up1")
            wait_for(lambda: bus.alive(alive_key, 0.5), 20.0, "the relay to come up", interval_s=0.2)
            h = _latest_pid(bus)
            os.kill(h, signal.SIGKILL)
            wait_for(
                lambda: _latest_pid(bus) not in (None, h), 20.0, "the relay to be restarted", interval_s=0.2
            )
        finally:
            bus.close()
        status = subprocess.run(
            intercept_argv("status", "--json", "--wait", "2.5"),
            cwd=REPO,
            capture_output=True,
            text=True,
            timeout=60,
            env=child_env(f"tcp/127.0.0.1:{port}"),
        )
        listed = json.loads(status.stdout)["instances"]
        relay = [i for i in listed if (i["service"], i["id"]) == ("relay", "up1")]
        assert relay and relay[0]["health"] is not None, status.stdout
        procs = _descendants(up.pid)
        assert len(procs) >= 2
        t0 = time.monotonic()
        up.send_signal(signal.SIGINT)
        up.wait(timeout=10)
        assert time.monotonic() - t0 < 5.0
        wait_for(lambda: not any(_alive(p) for p in procs), 2.0, "every child to be gone")
    finally:
        if up.poll() is None:
            up.kill()
        log.close()
    text = (tmp_path / "up.log").read_text()
    assert "restarting" in text and "all stopped" in text


def _latest_pid(bus: Bus) -> int | None:
    from schemas.messages import Health

    got: list[Health] = []
    sub = bus.subscribe(bus.keys.health("relay", "up1"), Health, lambda m, _k: got.append(m))
    deadline = time.monotonic() + 5
    while not got and time.monotonic() < deadline:
        time.sleep(0.05)
    sub.undeclare()
    return got[-1].pid if got else None


def test_the_shipped_manifests_are_valid():
    for path in (REPO / "deploy").glob("*.yaml"):
        manifest = load_manifest(path)
        assert manifest.processes, path


def test_two_deployments_of_one_manifest_name_keep_their_own_service_configs():
    def site(db_path: str) -> Manifest:
        return Manifest(
            name="paper-server",
            processes=[
                {"name": "mapstore-main", "service": "mapstore", "id": "main", "config": {"db_path": db_path}}
            ],
        )

    first, second = Launcher(site("/site-a/samples.db")), Launcher(site("/site-b/samples.db"))
    # A restart reads the config file again: each launcher's must still be its own.
    for launcher, db_path in ((first, "/site-a/samples.db"), (second, "/site-b/samples.db")):
        argv = launcher.children[0].argv
        config = Path(argv[argv.index("--config") + 1])
        assert yaml.safe_load(config.read_text()) == {"db_path": db_path}


def test_up_with_one_bad_service_config_refuses_within_2_s_naming_file_and_field_and_starts_nothing(tmp_path):
    port = free_port_number()
    bad = tmp_path / "relay.yaml"
    bad.write_text("in_robot: x\nout_robto: y\n", encoding="utf-8")
    manifest = tmp_path / "manifest.yaml"
    manifest.write_text(
        yaml.safe_dump(
            {
                "name": "test-refuse",
                "bus": {"connect": [f"tcp/127.0.0.1:{port}"]},
                "processes": [
                    {"name": "router", "run": ["router", "--listen", f"tcp/127.0.0.1:{port}"]},
                    {"name": "good", "service": "tests.runtime.relay_adapter", "id": "g1", "config": {}},
                    {
                        "name": "bad",
                        "service": "tests.runtime.relay_adapter",
                        "id": "b1",
                        "config_file": str(bad),
                    },
                ],
            }
        )
    )
    t0 = time.monotonic()
    up = subprocess.Popen(
        intercept_argv("up", str(manifest)),
        cwd=REPO,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        stdout, stderr = up.communicate(timeout=10)
    except subprocess.TimeoutExpired:  # it started: stop what it started before failing
        _stop(up)
        raise
    took = time.monotonic() - t0
    assert up.returncode == 2, stderr
    [line] = stderr.splitlines()
    assert str(bad) in line and "out_robto" in line and "did you mean out_robot" in line, line
    assert took <= 2.0, f"refused after {took:.2f} s"
    assert "deployment" not in stdout and not _port_open(port), "nothing started"


def test_a_service_whose_config_file_is_deleted_under_it_is_marked_failed_once_and_not_restarted(tmp_path):
    from schemas.messages import Event

    port = free_port_number()
    endpoint = f"tcp/127.0.0.1:{port}"
    config = tmp_path / "relay.yaml"
    config.write_text("in_robot: x\n", encoding="utf-8")
    manifest = tmp_path / "manifest.yaml"
    manifest.write_text(
        yaml.safe_dump(
            {
                "name": "test-failed",
                "bus": {"connect": [endpoint]},
                "processes": [
                    {"name": "router", "run": ["router", "--listen", endpoint]},
                    {
                        "name": "relay",
                        "service": "tests.runtime.relay_adapter",
                        "id": "up1",
                        "config_file": str(config),
                    },
                    {"name": "other", "service": "tests.runtime.relay_adapter", "id": "up2", "config": {}},
                ],
            }
        )
    )
    log = open(tmp_path / "up.log", "wb")  # noqa: SIM115 - closed below
    up = subprocess.Popen(intercept_argv("up", str(manifest)), cwd=REPO, stdout=log, stderr=subprocess.STDOUT)
    events: list[Event] = []
    try:
        bus = Bus(BusConfig(zenoh_connect=[endpoint]), open_timeout_s=15)
        try:
            bus.subscribe(bus.keys.event("service_failed"), Event, lambda e, _k: events.append(e))
            for instance in ("up1", "up2"):
                key = bus.keys.alive("relay", instance)
                wait_for(lambda key=key: bus.alive(key, 0.5), 20.0, f"relay {instance} to come up", 0.2)
            pid = _latest_pid(bus)
            config.unlink()  # a restart would now fail on its settings
            os.kill(pid, signal.SIGKILL)
            wait_for(lambda: events, 20.0, "the service_failed event", interval_s=0.2)
            time.sleep(3.0)  # a restart loop would be back by now (backoff 0.5 s, 1 s, ...)
            assert len(events) == 1, events
            event = events[0]
            assert (event.kind, event.service, event.instance_id, event.severity) == (
                "service_failed", "relay", "up1", "alarm"
            )  # fmt: skip
            assert str(config) in event.text and "cannot read" in event.text, event.text
            assert not bus.alive(bus.keys.alive("relay", "up1"), 0.5)
            assert bus.alive(bus.keys.alive("relay", "up2"), 0.5), "the others keep running"
        finally:
            bus.close()
    finally:
        _stop(up)
        log.close()
    lines = (tmp_path / "up.log").read_text().splitlines()
    relay = [line for line in lines if line.split("|")[0].strip() == "relay"]
    assert sum("restarting (restart #" in line for line in relay) == 1, "\n".join(relay)
    [failed] = [line for line in relay if "failed:" in line]
    assert str(config) in failed and "not restarted" in failed


def _stop(up: subprocess.Popen) -> None:
    """Ctrl-C a launcher, so that it stops its processes (each in a session of its own); kill it if it hangs."""
    if up.poll() is None:
        up.send_signal(signal.SIGINT)
        try:
            up.wait(timeout=10)
        except subprocess.TimeoutExpired:
            up.kill()
            up.wait(timeout=5)
