"""The simulator as the devices of services running in lockstep: each robot's ARCOS line, each camera's video.

`SimDevices` resolves the addresses a manifest gives the services to the simulated hardware, as the simulator's
own servers lay them out (`intercept sim`): a bridge's `socket://127.0.0.1:<port>` is the robot the world
serves on that port, a camera's `http://127.0.0.1:<http_port>/cam/<id>.mjpg` is that camera. A stream's bytes
go through `sim.arcos_server.ArcosSession`, the protocol the TCP and pty servers speak; a capture's images
go through the camera service's own encode path (the `FrameSpec` its settings give). The harness steps the
simulation and calls `pump_streams()` and `push_frame()`; delivery runs on each service's worker queue.
"""

from __future__ import annotations

import re
from urllib.parse import urlparse

import numpy as np

from services.camera.core import FramePublisherCore, FrameSpec
from services.camera.grabber import CaptureOptions
from services.runtime.context import ServiceContext
from services.runtime.devices import ByteStream, Capture, DeviceError, OnClosed, OnData, OnFrame, OnStatus
from sim.arcos_server import ArcosSession
from sim.simulation import Simulation

_CAMERA_PATH = re.compile(r"^/cam/([A-Za-z0-9_.-]{1,64})\.mjpg$")


class SimStream:
    """A bridge's line to a simulated robot: writes reach the robot at the current sim time."""

    def __init__(self, ctx: ServiceContext, url: str, session: ArcosSession, on_data: OnData) -> None:
        self.url = url
        self.ctx = ctx
        self.session = session
        self._on_data = on_data
        self.open = True

    def write(self, data: bytes) -> None:
        """Client bytes to the robot now; its replies come back on the worker queue."""
        if not self.open:
            raise DeviceError(f"{self.url} is closed")
        self._deliver(self.session.receive(data, self.session.sim.t_s))

    def set_baud(self, baud: int) -> None:
        """A TCP line has no baud rate."""

    def close(self) -> None:
        """End the robot's session (it stops the robot, as a vanished client does)."""
        if self.open:
            self.open = False
            self.session.close()

    def pump(self) -> None:
        """Hand over what the robot sent since the last pump (SIPs, late replies)."""
        if self.open:
            t = self.session.sim.t_s
            self._deliver(self.session.expire(t) + self.session.poll())

    def _deliver(self, data: bytes) -> None:
        if data:
            received_ns = self.ctx.clock.now_ns()
            self.ctx.call_soon(lambda: self._on_data(data, received_ns) if self.open else None)


class SimCapture:
    """A camera service's capture of a simulated camera: the harness pushes rendered images."""

    def __init__(self, ctx: ServiceContext, cam_id: str, spec: FrameSpec, on_frame: OnFrame) -> None:
        self.ctx = ctx
        self.cam_id = cam_id
        self.core = FramePublisherCore(spec)
        self._on_frame = on_frame
        self.open = True

    def push(self, image: np.ndarray, stamp_ns: int) -> None:
        """An image captured at `stamp_ns`, through the camera's encode path, onto its worker queue."""
        if not self.open:
            return

        def deliver() -> None:
            frame = self.core.process(image, stamp_ns)
            if frame is not None:
                self._on_frame(frame)

        self.ctx.call_soon(deliver)

    def close(self) -> None:
        """Stop capturing."""
        self.open = False


class SimDevices:
    """The simulated world's robots and cameras at the addresses `intercept sim` serves them on."""

    def __init__(self, sim: Simulation, host: str = "127.0.0.1") -> None:
        self.sim = sim
        self.host = host
        self.robot_at_port = {spec.port: spec.id for spec in sim.world.robots}
        self.camera_ids = {c.id for c in sim.world.cameras}
        self.streams: list[SimStream] = []
        self.captures: dict[str, list[SimCapture]] = {}

    def robot_url(self, robot_id: str) -> str:
        """The address a bridge is given for a robot."""
        port = next(s.port for s in self.sim.world.robots if s.id == robot_id)
        return f"socket://{self.host}:{port}"

    def camera_url(self, cam_id: str) -> str:
        """The address a camera service is given for a camera."""
        return f"http://{self.host}:{self.sim.world.http_port}/cam/{cam_id}.mjpg"

    def for_context(self, ctx: ServiceContext) -> ContextDevices:
        """The devices as one service instance sees them."""
        return ContextDevices(self, ctx)

    def pump_streams(self) -> None:
        """Every open robot line: deliver what the robots sent."""
        for stream in self.streams:
            stream.pump()

    def push_frame(self, cam_id: str, image: np.ndarray, stamp_ns: int) -> None:
        """A rendered image of camera `cam_id` to every capture open on it."""
        for capture in self.captures.get(cam_id, []):
            capture.push(image, stamp_ns)

    def _open_stream(self, ctx: ServiceContext, url: str, on_data: OnData) -> SimStream:
        parsed = urlparse(url)
        robot_id = self.robot_at_port.get(parsed.port or -1) if parsed.scheme == "socket" else None
        if robot_id is None or parsed.hostname != self.host:
            raise DeviceError(f"cannot open {url}: no simulated robot there (robots: {self.robot_at_port})")
        session = ArcosSession(self.sim, robot_id, source=f"lockstep {url}")
        stream = SimStream(ctx, url, session, on_data)
        self.streams = [s for s in self.streams if s.open] + [stream]
        return stream

    def _open_capture(
        self, ctx: ServiceContext, source: str, spec: FrameSpec, on_frame: OnFrame
    ) -> SimCapture:
        parsed = urlparse(source)
        match = _CAMERA_PATH.match(parsed.path or "")
        cam_id = match.group(1) if match else None
        if (
            parsed.scheme != "http"
            or parsed.hostname != self.host
            or parsed.port != self.sim.world.http_port
            or cam_id not in self.camera_ids
        ):
            raise DeviceError(f"cannot open {source}: no simulated camera there (cameras: {self.camera_ids})")
        capture = SimCapture(ctx, cam_id, spec, on_frame)
        self.captures.setdefault(cam_id, []).append(capture)
        return capture


class ContextDevices:
    """`services.runtime.devices.Devices` for one service instance, on the simulated world."""

    def __init__(self, world: SimDevices, ctx: ServiceContext) -> None:
        self._world, self._ctx = world, ctx

    def open_stream(self, url: str, baud: int, on_data: OnData, on_closed: OnClosed) -> ByteStream:
        """The robot served at `url`."""
        return self._world._open_stream(self._ctx, url, on_data)

    def open_capture(
        self, source: str, spec: FrameSpec, options: CaptureOptions, on_frame: OnFrame, on_status: OnStatus
    ) -> Capture:
        """The camera served at `source`."""
        return self._world._open_capture(self._ctx, source, spec, on_frame)
