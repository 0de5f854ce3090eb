"""`intercept sim` in real time: robot ports, MJPEG cameras, ground truth on the bus."""

from __future__ import annotations

import json
import socket
import threading
import time

import cv2
import pytest

from schemas.messages import TruthPeople, TruthRobot
from services.runtime.errors import UserError
from sim import cli
from sim.bench import simulator as bench
from sim.world import load_world
from tests.sim.arcos_client import cmd_int, connect_and_open, decode_sip
from tests.support import free_port_base


def test_sim_command_serves_each_robot_of_the_world_and_exits_after_duration(capsys):
    base = free_port_base(len(load_world("office").robots))
    assert cli.main(["--world", "office", "--port-base", str(base), "--no-cameras", "--duration", "1.0"]) == 0
    out = capsys.readouterr().out
    assert f"robot r1: ARCOS tcp/127.0.0.1:{base}" in out
    assert f"robot r2: ARCOS tcp/127.0.0.1:{base + 1}" in out


def test_sim_command_rejects_an_unknown_world():
    with pytest.raises(UserError, match="no world 'nowhere'"):
        cli.main(["--world", "nowhere", "--no-cameras", "--duration", "0.1"])


def test_runner_drives_robots_independently_on_their_own_ports():
    with cli.SimRunner("office", port_base=0, cameras=False) as runner:
        ports = runner.ports
        assert set(ports) == {"r1", "r2"} and ports["r1"] != ports["r2"]
        sock, reader, _ = connect_and_open(ports["r2"])
        try:
            sock.sendall(cmd_int(11, 200))  # VEL 200 mm/s
            deadline = time.monotonic() + 3.0
            v_mm_s = 0.0
            while time.monotonic() < deadline and v_mm_s < 190:
                data = reader.next_of(0x32, timeout_s=0.5)
                assert data is not None
                sip = decode_sip(data)
                v_mm_s = (sip.lvel + sip.rvel) / 2
            assert v_mm_s >= 190
            assert runner.sim.robot("r1").v_mps == 0.0, "r1 is not driven by r2's link"
        finally:
            sock.close()


def test_runner_serves_each_camera_as_mjpeg_of_the_configured_size():
    with cli.SimRunner("paper", port_base=0, http_port=0) as runner:
        url = runner.camera_urls()["cam0"]
        deadline = time.monotonic() + 20.0
        while runner.frames_rendered["cam0"] < 1 and time.monotonic() < deadline:
            time.sleep(0.05)  # the renderer casts its static scene first (a few seconds)
        got: list = []

        def grab() -> None:
            params = [cv2.CAP_PROP_OPEN_TIMEOUT_MSEC, 5000, cv2.CAP_PROP_READ_TIMEOUT_MSEC, 5000]
            cap = cv2.VideoCapture(url, cv2.CAP_FFMPEG, params)
            ok, frame = cap.read()
            cap.release()
            got.append(frame if ok else None)

        t = threading.Thread(target=grab, daemon=True)
        t.start()
        t.join(timeout=20.0)
        assert got and got[0] is not None, f"no frame from {url}"
        assert got[0].shape == (480, 640, 3)


def runner_world_start(name: str) -> tuple[float, float, float]:
    return load_world(name).robots[0].start


def test_runner_publishes_ground_truth_on_the_bus(router, bus):
    robots: list[TruthRobot] = []
    people: list[TruthPeople] = []
    bus.subscribe(bus.keys.truth("robot", "r1"), TruthRobot, lambda m, _k: robots.append(m))
    bus.subscribe(bus.keys.truth("people"), TruthPeople, lambda m, _k: people.append(m))
    with cli.SimRunner("paper", port_base=0, cameras=False, connect=router.endpoint):
        deadline = time.monotonic() + 10.0
        while time.monotonic() < deadline and not (len(robots) >= 3 and people):
            time.sleep(0.05)
    assert len(robots) >= 3 and people, "no truth within 10 s"
    first = robots[0]
    start = runner_world_start("paper")
    assert (first.robot_id, first.x_m, first.y_m) == ("r1", start[0], start[1])
    assert robots[-1].stamp_ns > first.stamp_ns


def test_bench_reports_render_time_and_lockstep_speedup(capsys):
    assert bench.main(["--json", "--frames", "3", "--sim-seconds", "2"]) == 0
    result = json.loads(capsys.readouterr().out)
    assert result["render_ms_median"] > 0 and result["lockstep_speedup"] > 1
    assert "peer" in result


def test_sim_command_refuses_to_start_when_a_robot_port_is_taken():
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen(1)
        port = taken.getsockname()[1]
        argv = ["--world", "paper", "--port-base", str(port), "--no-cameras", "--duration", "0.5"]
        with pytest.raises(UserError, match=f"robot r1: cannot listen on 127.0.0.1:{port}"):
            cli.main(argv)
