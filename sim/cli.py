"""`intercept sim`: the simulator in real time. Robots on ARCOS/TCP, cameras on MJPEG/HTTP, truth on the bus.

intercept sim --world paper [--rate 1.0] [--seed 0] [--host 127.0.0.1] [--port-base N] [--http-port N]
              [--connect tcp/127.0.0.1:7447] [--duration S] [--no-cameras]
"""

from __future__ import annotations

import argparse
import errno
import logging
import threading
import time
from collections import Counter
from typing import Any

import cv2

from services.runtime.errors import CommandParser, UserError, port_number, positive_float
from services.runtime.signals import StopSignals
from sim.arcos_server import ArcosTcpServer
from sim.camera_scene import CastCancelled
from sim.simulation import RealtimeRunner, Simulation
from sim.truth import FrameLog, ServedFrame, TruthServer
from sim.world import World, load_world

log = logging.getLogger("sim")


class SimRunner:
    """The whole simulator running in real time × `rate`; `start()` / `stop()`, usable from tests.

    Robot ports: the world's, or `port_base + i` for the i-th robot (`port_base=0`: a free port each; read
    them from `ports`). `http_port=0` picks a free MJPEG port. `connect`: a zenoh endpoint to publish ground
    truth to (TruthRobot per robot and TruthPeople at `truth_hz`, stamped with the wall clock) and to answer
    truth queries on (`sim.truth.TruthServer`). `stop()` returns within `STOP_BUDGET_S`.
    """

    STOP_BUDGET_S = 0.6  # for the threads to finish; the sockets and the bus close after

    def __init__(
        self,
        world: World | str,
        seed: int = 0,
        rate: float = 1.0,
        host: str = "127.0.0.1",
        port_base: int | None = None,
        http_port: int | None = None,
        connect: str | None = None,
        cameras: bool = True,
        truth_hz: float = 10.0,
    ) -> None:
        self.sim = Simulation(world, seed=seed)
        self.world = self.sim.world
        self.rate = rate
        self.host = host
        self.port_base = port_base
        self.http_port = self.world.http_port if http_port is None else http_port
        self.connect = connect
        self.cameras = cameras and bool(self.world.cameras)
        self.truth_hz = truth_hz
        self.stopping = threading.Event()
        self.runner = RealtimeRunner(self.sim, rate=rate)
        self.servers: dict[str, ArcosTcpServer] = {}
        self.mjpeg: Any = None
        self.bus: Any = None
        self._threads: list[threading.Thread] = []
        self.frames_rendered: Counter[str] = Counter()
        self.served_frames = FrameLog()
        self.truth: TruthServer | None = None

    @property
    def ports(self) -> dict[str, int]:
        """Robot id -> the TCP port its ARCOS server listens on."""
        return {rid: s.port for rid, s in self.servers.items()}

    def camera_urls(self) -> dict[str, str]:
        """Camera id -> its MJPEG URL."""
        if self.mjpeg is None:
            return {}
        port = getattr(self.mjpeg, "port", self.http_port)
        return {c.id: f"http://{self.host}:{port}/cam/{c.id}.mjpg" for c in self.world.cameras}

    def start(self) -> SimRunner:
        """Start physics, robot servers, cameras and truth publishing; returns self."""
        try:
            if self.connect:  # first: no router means nothing starts
                from services.runtime import Bus, BusConfig

                self.bus = Bus(BusConfig.from_env(zenoh_mode="client", zenoh_connect=[self.connect]))
            for i, spec in enumerate(self.world.robots):
                port = (
                    spec.port
                    if self.port_base is None
                    else (0 if self.port_base == 0 else self.port_base + i)
                )
                self.servers[spec.id] = ArcosTcpServer(self.sim, spec.id, self.host, port).start()
            if self.cameras:
                from sim.mjpeg import MjpegServer

                self.mjpeg = MjpegServer(
                    self.host, self.http_port, cameras=[c.id for c in self.world.cameras]
                )
                self.mjpeg.start()
                for cam in self.world.cameras:
                    self._spawn(self._camera_loop, cam.id, f"sim-cam-{cam.id}")
            if self.bus is not None:
                self.truth = TruthServer(
                    self.bus, self.sim, self.served_frames, self.stopping,
                    renderer=lambda cam_id: self.sim.renderer(cam_id, cancel=self.stopping),
                    serving_cameras=self.cameras, truth_hz=self.truth_hz,
                ).start([c.id for c in self.world.cameras])  # fmt: skip
                self._threads += self.truth.threads
            self.runner.start()
        except Exception:
            self.stop()
            raise
        return self

    def _spawn(self, fn: Any, arg: Any, name: str) -> None:
        t = threading.Thread(target=fn, args=(() if arg is None else (arg,)), name=name, daemon=True)
        t.start()
        self._threads.append(t)

    def _camera_loop(self, cam_id: str) -> None:
        spec = next(c for c in self.world.cameras if c.id == cam_id)
        try:
            renderer = self.sim.renderer(cam_id, cancel=self.stopping)
        except CastCancelled:
            return
        period_s = 1.0 / spec.fps
        next_t = self.sim.t_s
        while not self.stopping.is_set():
            with self.sim.lock:
                t, bodies, people = self.sim.t_s, self.sim.robot_bodies(), self.sim.people()
            stamp_ns = time.time_ns()
            if t + 1e-9 < next_t:
                self.stopping.wait(min(0.05, (next_t - t) / self.rate))
                continue
            next_t = max(next_t + period_s, t)
            try:
                frame = renderer.render(t, bodies, people)
                ok, jpeg = cv2.imencode(
                    ".jpg", frame.image_bgr, [cv2.IMWRITE_JPEG_QUALITY, spec.jpeg_quality]
                )
                if ok:
                    self.mjpeg.update(cam_id, jpeg.tobytes())
                    served = ServedFrame(stamp_ns, t, tuple(bodies), people, served_ns=time.time_ns())
                    self.served_frames.add(cam_id, served)
                    self.frames_rendered[cam_id] += 1
            except Exception:  # a render bug must not take the robots down
                log.exception("camera %s: render failed", cam_id)
                self.stopping.wait(1.0)

    def stop(self) -> None:
        """Stop everything within about a second (idempotent). Every loop polls `stopping` at least every
        50 ms and a first static cast is abandoned between bands; a thread still busy after
        `STOP_BUDGET_S` (a daemon, reading only) is left to end with the process."""
        self.stopping.set()
        deadline = time.monotonic() + self.STOP_BUDGET_S
        self.runner.stop(timeout_s=self.STOP_BUDGET_S)
        for t in self._threads:
            t.join(timeout=max(0.0, deadline - time.monotonic()))
        late = [t.name for t in self._threads if t.is_alive()]
        if late:
            log.warning("stop: threads still busy after %.1f s: %s", self.STOP_BUDGET_S, ", ".join(late))
        for server in self.servers.values():
            server.stop()
        if self.mjpeg is not None:
            self.mjpeg.stop()
        if self.bus is not None:
            self.bus.close()

    def __enter__(self) -> SimRunner:
        return self.start()

    def __exit__(self, *_exc: object) -> None:
        self.stop()


def build_parser() -> argparse.ArgumentParser:
    """The `intercept sim` argument parser."""
    p = CommandParser(prog="intercept sim", description=__doc__.splitlines()[0])
    p.add_argument(
        "--world", default="paper", help="shipped world name (paper, office, hall) or a world file"
    )
    p.add_argument(
        "--rate", type=positive_float, default=1.0, help="sim seconds per wall second (default 1.0)"
    )
    p.add_argument("--seed", type=int, default=0, help="random seed for noise (default 0)")
    p.add_argument("--host", default="127.0.0.1", help="address to listen on (default 127.0.0.1)")
    p.add_argument(
        "--port-base", type=port_number, default=None, help="first robot's ARCOS port (default: the world's)"
    )
    p.add_argument(
        "--http-port", type=port_number, default=None, help="MJPEG server port (default: the world's)"
    )
    p.add_argument("--connect", default=None, help="zenoh endpoint to publish ground truth to")
    p.add_argument("--duration", type=positive_float, default=None, help="exit after this many wall seconds")
    p.add_argument("--no-cameras", action="store_true", help="do not render or serve cameras")
    return p


def main(argv: list[str] | None = None) -> int:
    """Run the simulator until SIGINT/SIGTERM (or --duration); raises UserError for a bad option or world,
    a port in use, or no router at `--connect`."""
    args = build_parser().parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(levelname)s %(message)s")
    world = load_world(args.world)  # UserError: a world that does not load or make sense
    stop = StopSignals()  # before anything slow: a signal during start is kept and ends the run after it
    try:
        runner = SimRunner(
            world, seed=args.seed, rate=args.rate, host=args.host, port_base=args.port_base,
            http_port=args.http_port, connect=args.connect, cameras=not args.no_cameras,
        )  # fmt: skip
        try:
            runner.start()
        except OSError as exc:  # a port in use: the message names robot or cameras and the address
            if exc.errno not in (errno.EADDRINUSE, errno.EADDRNOTAVAIL, errno.EACCES):
                raise
            raise UserError(
                f"{exc.strerror}: stop what holds the port, or give another with --port-base / --http-port"
            ) from None
        for rid, port in runner.ports.items():
            print(f"robot {rid}: ARCOS tcp/{args.host}:{port}", flush=True)
        for cam, url in runner.camera_urls().items():
            print(f"camera {cam}: {url}", flush=True)
        try:
            stop.wait(args.duration)
        finally:
            t0 = time.monotonic()
            runner.stop()
            log.info("stopped in %.2f s", time.monotonic() - t0)
    finally:
        stop.close()
    return 0
