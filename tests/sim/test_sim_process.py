"""The real `intercept sim` process: truth answered over a real router, and a fast exit on SIGTERM."""

from __future__ import annotations

import platform
import re
import signal
import socket
import subprocess
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass, field

import pytest

from schemas.messages import (
    TruthGroundPixelRequest,
    TruthGroundPixels,
    TruthMask,
    TruthMaskRequest,
    TruthRobot,
)
from sim.truth import decode_mask
from tests.sim.arcos_client import cmd_int, connect_and_open
from tests.support import REPO, SYS_TGKILL, Inbox, child_env, intercept_argv, signal_other_thread, wait_for

STOP_LIMIT_S = 1.0


@dataclass
class SimProcess:
    """`intercept sim` as a child process, its stdout collected."""

    proc: subprocess.Popen
    lines: list[str] = field(default_factory=list)

    def output(self) -> str:
        return "".join(self.lines)

    def announced(self, pattern: str) -> re.Match | None:
        return re.search(pattern, self.output())

    def terminate_timed(self, timeout_s: float = 10.0) -> float:
        """SIGTERM it; the seconds until it exited (fails the test if it needs killing)."""
        t0 = time.monotonic()
        self.proc.send_signal(signal.SIGTERM)
        try:
            self.proc.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait(timeout=5)
            pytest.fail(f"intercept sim ignored SIGTERM for {timeout_s} s")
        return time.monotonic() - t0


@pytest.fixture
def start_sim(router) -> Iterator:
    started: list[SimProcess] = []

    def start(world: str = "paper") -> SimProcess:
        # Port 0: the simulator binds free ports itself and announces them (robot r2 needs no base + 1).
        argv = intercept_argv(
            "sim", "--world", world, "--port-base", "0", "--http-port", "0", "--connect", router.endpoint
        )  # fmt: skip
        proc = subprocess.Popen(
            argv, cwd=REPO, env=child_env(router.endpoint), stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT, text=True,
        )  # fmt: skip
        sp = SimProcess(proc)
        started.append(sp)
        threading.Thread(target=lambda: sp.lines.extend(iter(proc.stdout.readline, "")), daemon=True).start()

        def up() -> bool:
            if proc.poll() is not None:
                pytest.fail(f"intercept sim exited with {proc.returncode}:\n{sp.output()[-3000:]}")
            return bool(sp.announced(r"camera \w+: http://"))

        wait_for(up, 30.0, "intercept sim to announce its cameras")
        return sp

    yield start
    for sp in started:
        if sp.proc.poll() is None:
            sp.proc.kill()
            sp.proc.wait(timeout=5)


def ask_mask(bus, request: TruthMaskRequest) -> TruthMask | None:
    replies = bus.get(bus.keys.truth_mask(request.cam_id), request, TruthMask, timeout_s=2.0)
    return replies[0] if replies else None


def test_sim_answers_true_masks_and_ground_pixels_over_the_bus(router, bus, start_sim) -> None:
    robots = Inbox()
    bus.subscribe(bus.keys.truth("robot", "r1"), TruthRobot, robots)
    start_sim("paper")
    wait_for(lambda: len(robots) > 0, 15.0, "truth poses of r1")
    pose = robots.all()[-1]

    def newest_mask() -> TruthMask | None:
        reply = ask_mask(bus, TruthMaskRequest(stamp_ns=time.time_ns(), cam_id="cam0"))
        return reply if reply is not None and reply.known else None

    mask_msg = wait_for(newest_mask, 30.0, "a known mask of cam0 (the first frame is served)", interval_s=0.3)
    assert mask_msg.legend == {1: "robot:r1"}
    assert 0 < mask_msg.stamp_ns <= time.time_ns()
    mask = decode_mask(mask_msg)
    assert mask.shape == (480, 640)

    ground = bus.get(
        bus.keys.truth_ground_pixel("cam0"),
        TruthGroundPixelRequest(stamp_ns=1, cam_id="cam0", points=((pose.x_m, pose.y_m), (-9.0, -9.0))),
        TruthGroundPixels,
        timeout_s=5.0,
    )
    assert ground, "no ground-pixel answer"
    (u, v), off_site = ground[0].pixels
    assert ground[0].visible == (True, False) and off_site is None
    # The floor point under the robot's centre is hidden by its body: the mask labels it as robot r1.
    assert mask[int(round(v)), int(round(u))] == 1

    old = ask_mask(
        bus, TruthMaskRequest(stamp_ns=1, cam_id="cam0", frame_stamp_ns=time.time_ns() - 60 * 10**9)
    )
    assert old is not None and not old.known and "kept" in old.reason

    # A payload of the wrong schema is refused with an error reply; the next good query is still answered.
    errors = [r for r in bus.session.get(bus.keys.truth_mask("cam0"), payload=pose.encode(), timeout=2.0)]
    assert errors and errors[0].err is not None and b"TruthMaskRequest" in errors[0].err.payload.to_bytes()
    assert newest_mask() is not None


def _read_until_frame(sock: socket.socket, timeout_s: float) -> bool:
    sock.settimeout(timeout_s)
    got = b""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        chunk = sock.recv(65536)
        if not chunk:
            return False
        got += chunk
        if got.count(b"--intercept-frame") >= 2:
            return True
    return False


def test_sim_exits_within_a_second_of_sigterm_while_casting_its_cameras(start_sim) -> None:
    sim = start_sim("office")  # two cameras: each casts its static scene (seconds on a busy machine) first
    assert sim.terminate_timed() < STOP_LIMIT_S
    assert sim.proc.returncode == 0


def test_sim_exits_within_a_second_of_sigterm_while_serving_clients(start_sim) -> None:
    sim = start_sim("office")
    http = int(sim.announced(r"camera cam0: http://127\.0\.0\.1:(\d+)/").group(1))
    port = int(sim.announced(r"robot r1: ARCOS tcp/127\.0\.0\.1:(\d+)").group(1))
    arcos, _reader, _ = connect_and_open(port)
    streams = []
    try:
        arcos.sendall(cmd_int(11, 200))  # VEL 200 mm/s: the robot drives while we stop
        for cam in ("cam0", "cam1"):
            s = socket.create_connection(("127.0.0.1", http), timeout=5.0)
            s.sendall(f"GET /cam/{cam}.mjpg HTTP/1.0\r\n\r\n".encode())
            streams.append(s)
        for s in streams:
            assert _read_until_frame(s, 30.0), "no MJPEG frames"
        assert sim.terminate_timed() < STOP_LIMIT_S
        assert sim.proc.returncode == 0
    finally:
        arcos.close()
        for s in streams:
            s.close()


@pytest.mark.skipif(SYS_TGKILL is None, reason=f"tgkill syscall number unknown on {platform.machine()}")
def test_sim_exits_within_a_second_of_a_sigterm_that_lands_on_one_of_its_threads(start_sim) -> None:
    sim = start_sim("paper")
    t0 = time.monotonic()
    signal_other_thread(sim.proc.pid, signal.SIGTERM)
    try:
        sim.proc.wait(timeout=10.0)
    except subprocess.TimeoutExpired:
        sim.proc.kill()
        sim.proc.wait(timeout=5)
        pytest.fail("intercept sim ignored a SIGTERM taken by one of its threads for 10 s")
    assert time.monotonic() - t0 < STOP_LIMIT_S
    assert sim.proc.returncode == 0
