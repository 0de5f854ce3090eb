"""`intercept bench console`: the console with 4 cameras at 15 fps and a viewer on each stream.

A router, the console service and a camera process (4 × 640×480 colour frames at 15 fps, raw or JPEG) run
as separate processes on loopback; one MJPEG client per camera reads the console's streams. Reported: the
frames each viewer got per second, and the console process's CPU use (user + system time over wall time,
from /proc), so "holds up" is a number.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import threading
import time
import urllib.request
from pathlib import Path

import cv2
import numpy as np

from schemas.messages import CameraFrame
from services.runtime import Bus, BusConfig
from services.runtime.errors import CommandParser, positive_float, positive_int
from services.runtime.net import free_tcp_port, wait_for_port

W, H = 640, 480


def _cameras(endpoint: str, n: int, fps: float, jpeg: bool, seconds: float) -> int:
    """The far process: `n` cameras publishing test frames at `fps` for `seconds`."""
    bus = Bus(BusConfig(zenoh_connect=[endpoint]))
    pubs = [bus.publisher(bus.keys.frame(f"bench{i}"), CameraFrame, kind="frame") for i in range(n)]
    rng = np.random.default_rng(1)
    base = rng.integers(0, 256, (H, W, 3), dtype=np.uint8)
    t0 = time.monotonic()
    seq = 0
    while time.monotonic() - t0 < seconds:
        img = np.roll(base, seq * 4, axis=1)
        for i, pub in enumerate(pubs):
            if jpeg:
                pixels, fmt = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, 80])[1].tobytes(), "jpeg"
            else:
                pixels, fmt = img.tobytes(), "bgr8"
            pub.put(
                CameraFrame(
                    stamp_ns=time.time_ns(),
                    cam_id=f"bench{i}",
                    seq=seq,
                    width=W,
                    height=H,
                    pixel_format=fmt,
                    pixels=pixels,
                )
            )
        seq += 1
        time.sleep(max(0.0, t0 + seq / fps - time.monotonic()))
    bus.close()
    return 0


def _viewer(url: str, seconds: float, counts: list[int], index: int) -> None:
    """Read an MJPEG stream for `seconds`, counting JPEG frames."""
    deadline = time.monotonic() + seconds
    try:
        with urllib.request.urlopen(url, timeout=10) as resp:
            buf = b""
            while time.monotonic() < deadline:
                chunk = resp.read(65536)
                if not chunk:
                    break
                buf += chunk
                while True:
                    start = buf.find(b"\xff\xd8")
                    end = buf.find(b"\xff\xd9", start + 2)
                    if start < 0 or end < 0:
                        break
                    counts[index] += 1
                    buf = buf[end + 2 :]
    except OSError:
        pass


def _cpu_s(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def run(cameras: int = 4, fps: float = 15.0, seconds: float = 15.0, jpeg: bool = False) -> dict:
    """Measure; returns the figures."""
    port, web = free_tcp_port(), free_tcp_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    cli = [sys.executable, "-m", "services.cli", "--log-level", "WARNING"]
    env = {
        **os.environ,
        **BusConfig(zenoh_connect=[endpoint]).child_env(),
        "INTERCEPT_CONSOLE_PORT": str(web),
    }
    procs = [subprocess.Popen([*cli, "router", "--listen", endpoint], stdout=subprocess.DEVNULL)]
    try:
        if not wait_for_port(port, 10):
            raise RuntimeError("the router did not start")
        console = subprocess.Popen([*cli, "service", "console", "--id", "bench"], env=env)
        procs.append(console)
        if not wait_for_port(web, 20):
            raise RuntimeError("the console did not start")
        cams = [
            sys.executable,
            "-m",
            "services.console.bench",
            "--cameras-process",
            endpoint,
            str(cameras),
            str(fps),
            str(int(jpeg)),
            str(seconds + 8),
        ]
        procs.append(subprocess.Popen(cams))
        time.sleep(3.0)  # frames flowing, the console knows every camera
        counts = [0] * cameras
        viewers = [
            threading.Thread(
                target=_viewer, args=(f"http://127.0.0.1:{web}/video/bench{i}.mjpg", seconds, counts, i)
            )
            for i in range(cameras)
        ]
        cpu0, t0 = _cpu_s(console.pid), time.monotonic()
        for v in viewers:
            v.start()
        for v in viewers:
            v.join(seconds + 10)
        cpu1, t1 = _cpu_s(console.pid), time.monotonic()
    finally:
        for p in reversed(procs):
            p.terminate()
        for p in procs:
            try:
                p.wait(timeout=5)
            except subprocess.TimeoutExpired:
                p.kill()
    elapsed = t1 - t0
    return {
        "part": "console",
        "peer": f"the cameras' own rate ({fps:g} fps each)",
        "cameras": cameras,
        "camera_fps": fps,
        "frames": "jpeg" if jpeg else "raw bgr8 (the console encodes JPEG once per frame)",
        "viewer_fps_min": round(min(counts) / elapsed, 2),
        "viewer_fps_mean": round(sum(counts) / cameras / elapsed, 2),
        "console_cpu_frac_of_one_core": round((cpu1 - cpu0) / elapsed, 3),
        "seconds": round(elapsed, 1),
    }


def main(argv: list[str]) -> int:
    """`intercept bench console [--json] [--cameras N] [--fps F] [--seconds S] [--jpeg]`."""
    if argv and argv[0] == "--cameras-process":
        endpoint, n, fps, jpeg, seconds = (
            argv[1],
            int(argv[2]),
            float(argv[3]),
            bool(int(argv[4])),
            float(argv[5]),
        )
        return _cameras(endpoint, n, fps, jpeg, seconds)
    p = CommandParser(prog="intercept bench console", description=__doc__)
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--cameras", type=positive_int, default=4)
    p.add_argument("--fps", type=positive_float, default=15.0)
    p.add_argument("--seconds", type=positive_float, default=15.0)
    p.add_argument(
        "--jpeg", action="store_true", help="cameras publish JPEG (as between hosts) instead of raw"
    )
    args = p.parse_args(argv)
    result = run(args.cameras, args.fps, args.seconds, args.jpeg)
    print(json.dumps(result) if args.json else json.dumps(result, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
