"""`intercept bench bus`: one-way latency through a real router between two processes.

The peer is raw zenoh-python in the same run: the same payload bytes, published and echoed without our
typed layer. One-way latency is half the round trip measured in this process (one clock).
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import threading
import time

import numpy as np
import zenoh

from schemas.messages import CameraFrame, Message, VelocityCommand
from services.runtime.bus import Bus
from services.runtime.config import BusConfig
from services.runtime.errors import CommandParser, positive_int
from services.runtime.net import free_tcp_port, wait_for_port


def _echo(connect: str) -> int:
    """The far process: echo typed messages (decode + re-encode) and raw payloads."""
    bus = Bus(BusConfig(zenoh_connect=[connect]))
    k = bus.keys
    typed = {"small": VelocityCommand, "frame": CameraFrame}
    for name, model in typed.items():
        pub = bus.publisher(k.bench(f"{name}-pong"), model, kind="frame" if name == "frame" else "command")
        bus.subscribe(k.bench(f"{name}-ping"), model, lambda msg, _k, pub=pub: pub.put(msg))
    raw_pub = bus.session.declare_publisher(
        k.bench("raw-pong"), congestion_control=zenoh.CongestionControl.BLOCK, express=True
    )
    bus.session.declare_subscriber(k.bench("raw-ping"), lambda s: raw_pub.put(s.payload))
    bus.declare_alive(k.bench("echo-ready"))
    sys.stdin.read()  # until the parent closes our stdin
    bus.close()
    return 0


def _round_trips(send, n: int, warmup: int, timeout_s: float = 5.0) -> list[float]:
    """Send `n + warmup` pings one at a time; round-trip times in seconds (warm-up dropped)."""
    times: list[float] = []
    for i in range(n + warmup):
        done = threading.Event()
        t0 = time.perf_counter()
        send(done)
        if not done.wait(timeout_s):
            raise RuntimeError("echo did not answer within 5 s")
        if i >= warmup:
            times.append(time.perf_counter() - t0)
    return times


def _measure(bus: Bus, name: str, model: type[Message], message: Message, n: int) -> float:
    k = bus.keys
    pending: list[threading.Event] = []
    bus.subscribe(k.bench(f"{name}-pong"), model, lambda _m, _k: pending and pending.pop().set())
    pub = bus.publisher(k.bench(f"{name}-ping"), model, kind="frame" if name == "frame" else "command")

    def send(done: threading.Event) -> None:
        pending.append(done)
        pub.put(message)

    return statistics.median(_round_trips(send, n, warmup=max(5, n // 10))) / 2 * 1e3


def _measure_raw(bus: Bus, payload: bytes, n: int) -> float:
    k = bus.keys
    pending: list[threading.Event] = []
    bus.session.declare_subscriber(k.bench("raw-pong"), lambda _s: pending and pending.pop().set())
    pub = bus.session.declare_publisher(
        k.bench("raw-ping"), congestion_control=zenoh.CongestionControl.BLOCK, express=True
    )

    def send(done: threading.Event) -> None:
        pending.append(done)
        pub.put(payload)

    return statistics.median(_round_trips(send, n, warmup=max(5, n // 10))) / 2 * 1e3


def run(n_small: int = 1000, n_frame: int = 100) -> dict:
    """Start a router and an echo process on loopback, measure, stop both; the figures as a dict."""
    port = free_tcp_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    cli = [sys.executable, "-m", "services.cli", "--log-level", "WARNING"]
    router = subprocess.Popen([*cli, "router", "--listen", endpoint], stdout=subprocess.DEVNULL)
    echo = None
    try:
        if not wait_for_port(port, 10.0):
            raise RuntimeError("the router did not start")
        echo = subprocess.Popen([*cli, "bench", "bus", "--echo", endpoint], stdin=subprocess.PIPE)
        with Bus(BusConfig(zenoh_connect=[endpoint])) as bus:
            deadline = time.monotonic() + 15
            while not bus.alive(bus.keys.bench("echo-ready"), 0.5):
                if time.monotonic() > deadline:
                    raise RuntimeError("the echo process did not come up")
            small = VelocityCommand(stamp_ns=time.time_ns(), robot_id="bench", v_mps=0.25, omega_radps=-0.5)
            image = np.random.default_rng(0).integers(0, 256, (480, 640, 3), dtype=np.uint8)
            frame = CameraFrame(
                stamp_ns=time.time_ns(),
                cam_id="bench",
                seq=1,
                width=640,
                height=480,
                pixel_format="bgr8",
                pixels=image.tobytes(),
            )
            typed_ms = _measure(bus, "small", VelocityCommand, small, n_small)
            raw_ms = _measure_raw(bus, small.encode(), n_small)
            frame_ms = _measure(bus, "frame", CameraFrame, frame, n_frame)
    finally:
        if echo is not None and echo.stdin is not None:
            echo.stdin.close()
            try:
                echo.wait(timeout=5)
            except subprocess.TimeoutExpired:
                echo.kill()
        router.terminate()
        router.wait(timeout=5)
    return {
        "part": "bus",
        "peer": "raw zenoh-python (same payload, no typed layer), same run, same router",
        "small_one_way_ms_median": round(typed_ms, 4),
        "raw_zenoh_small_one_way_ms_median": round(raw_ms, 4),
        "small_typed_over_raw_ratio": round(typed_ms / raw_ms, 3),
        "frame_640x480_one_way_ms_median": round(frame_ms, 4),
        "frame_bytes": len(frame.encode()),
        "n_small": n_small,
        "n_frame": n_frame,
    }


def main(argv: list[str]) -> int:
    """`intercept bench bus [--json] [--small N] [--frames N]`."""
    p = CommandParser(prog="intercept bench bus", description=__doc__)
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--small", type=positive_int, default=1000, help="small-message round trips")
    p.add_argument("--frames", type=positive_int, default=100, help="640x480 frame round trips")
    p.add_argument("--echo", metavar="ENDPOINT", help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if args.echo:
        return _echo(args.echo)
    result = run(args.small, args.frames)
    print(json.dumps(result) if args.json else json.dumps(result, indent=2))
    return 0
