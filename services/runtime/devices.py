"""The hardware a service reaches through its context: byte streams (a robot's serial line) and video captures.

Live, a stream is a pyserial port (a device path or any pyserial URL such as `socket://host:port`) read on a
thread of its own, and a capture is an OpenCV source read by the camera grabber's thread. In lockstep
evaluation the simulator provides the same interfaces on its own clock (`services.runtime.lockstep`), so a
service's adapter runs unchanged on either.

Callbacks of a stream (`on_data`, `on_closed`) run on the service's worker thread. A capture's `on_frame` runs
on the capture's own thread live (publishers are thread-safe; a frame is not worth a queue hop) and on the
worker thread in lockstep; its `on_status` runs on the worker thread.
"""

from __future__ import annotations

import contextlib
import logging
import select
import threading
from collections.abc import Callable
from typing import TYPE_CHECKING, Protocol

import serial

from schemas.messages import CameraFrame

if TYPE_CHECKING:
    from services.camera.core import FrameSpec
    from services.camera.grabber import CaptureOptions
    from services.runtime.context import ServiceContext

log = logging.getLogger("intercept.devices")

OnData = Callable[[bytes, int], None]
"""on_data(bytes, received_ns): bytes read from a stream and the time they arrived."""
OnClosed = Callable[[str], None]
"""on_closed(reason): the stream ended (EOF, an I/O error); it is closed."""
OnFrame = Callable[[CameraFrame], None]
OnStatus = Callable[[str, str], None]
"""on_status(state, text) with state "fault" or "ok"."""


class DeviceError(Exception):
    """A device could not be opened or used; the message says which and why."""


def is_serial_device(url: str) -> bool:
    """True for a local serial device path (baud rates apply), False for a URL such as `socket://...`."""
    return "://" not in url


class ByteStream(Protocol):
    """An open byte stream to a device."""

    url: str

    def write(self, data: bytes) -> None:
        """Send bytes; raises DeviceError when the stream is broken."""
        ...

    def set_baud(self, baud: int) -> None:
        """Change the line rate (serial devices; a no-op elsewhere)."""
        ...

    def close(self) -> None:
        """Close the stream (idempotent); `on_closed` is not called for a close asked for."""
        ...


class Capture(Protocol):
    """An open video source."""

    def close(self) -> None:
        """Stop capturing (idempotent)."""
        ...


class Devices(Protocol):
    """What a service may open."""

    def open_stream(self, url: str, baud: int, on_data: OnData, on_closed: OnClosed) -> ByteStream:
        """Open a byte stream; raises DeviceError if it cannot be opened."""
        ...

    def open_capture(
        self, source: str, spec: FrameSpec, options: CaptureOptions, on_frame: OnFrame, on_status: OnStatus
    ) -> Capture:
        """Start capturing `source`, encoding frames as `spec` says (the camera service's encode path)."""
        ...


class SerialStream:
    """A pyserial port read on its own thread; what it reads goes to the worker thread with its receipt time."""

    def __init__(self, ctx: ServiceContext, url: str, baud: int, on_data: OnData, on_closed: OnClosed):
        self.url = url
        self._ctx = ctx
        try:
            self._port = serial.serial_for_url(url, baudrate=baud, timeout=0, write_timeout=2.0)
        except (serial.SerialException, OSError, ValueError) as exc:
            raise DeviceError(f"cannot open {url}: {exc}") from exc
        self._on_data, self._on_closed = on_data, on_closed
        self._closing = threading.Event()
        self._lock = threading.Lock()
        self._thread = threading.Thread(target=self._read_loop, name=f"stream-{url}", daemon=True)
        self._thread.start()

    def write(self, data: bytes) -> None:
        """Send bytes; raises DeviceError when the port is broken or closed."""
        with self._lock:
            if self._closing.is_set():
                raise DeviceError(f"{self.url} is closed")
            try:
                self._port.write(data)
            except (serial.SerialException, OSError) as exc:
                raise DeviceError(f"write failed: {exc}") from exc

    def set_baud(self, baud: int) -> None:
        """Flush what is queued, then change the line rate (serial devices only)."""
        if not is_serial_device(self.url):
            return
        with self._lock:
            self._port.flush()
            self._port.baudrate = baud

    def close(self) -> None:
        """Flush and close the port and end the reader thread."""
        if self._closing.is_set():
            return
        self._closing.set()
        if threading.current_thread() is not self._thread:
            self._thread.join(timeout=1.0)
        with self._lock, contextlib.suppress(serial.SerialException, OSError):
            self._port.flush()
            self._port.close()

    def _read_loop(self) -> None:
        clock = self._ctx.clock
        reason = ""
        try:
            while not self._closing.is_set():
                ready, _, _ = select.select([self._port.fileno()], [], [], 0.05)
                if not ready:
                    continue
                received_ns = clock.now_ns()
                data = self._port.read(4096)
                if not data:
                    if not is_serial_device(self.url):
                        reason = "connection closed by the robot"
                        break
                    continue
                self._ctx.call_soon(lambda d=data, t=received_ns: self._on_data(d, t))
        except (serial.SerialException, OSError, ValueError, TypeError) as exc:
            reason = f"read failed: {exc}"  # ValueError/TypeError: a port closed under select
        if reason and not self._closing.is_set():
            self._closing.set()
            with self._lock, contextlib.suppress(serial.SerialException, OSError):
                self._port.close()
            self._ctx.call_soon(lambda: self._on_closed(reason))


class GrabberCapture:
    """The camera grabber (OpenCV capture, reconnect with backoff) on its own thread."""

    def __init__(
        self,
        ctx: ServiceContext,
        source: str,
        spec: FrameSpec,
        options: CaptureOptions,
        on_frame: OnFrame,
        on_status: OnStatus,
    ) -> None:
        from services.camera.core import FramePublisherCore
        from services.camera.grabber import Grabber

        self._stop = threading.Event()
        grabber = Grabber(
            source,
            FramePublisherCore(spec),
            on_frame,
            lambda state, text: ctx.call_soon(lambda: on_status(state, text)),
            options,
            clock_ns=ctx.clock.now_ns,
            stop=self._stop,
        )
        self._join_s = options.read_timeout_s + 1.0
        self._thread = threading.Thread(target=grabber.run, name=f"camera-{spec.cam_id}", daemon=True)
        self._thread.start()

    def close(self) -> None:
        """Stop the grabber and wait for its thread (at most the read timeout and a second)."""
        self._stop.set()
        self._thread.join(timeout=self._join_s)


class LiveDevices:
    """The host's devices: pyserial streams and OpenCV captures."""

    def __init__(self, ctx: ServiceContext) -> None:
        self._ctx = ctx

    def open_stream(self, url: str, baud: int, on_data: OnData, on_closed: OnClosed) -> ByteStream:
        """A pyserial port (`/dev/ttyUSB0`, `socket://host:port`, any pyserial URL)."""
        return SerialStream(self._ctx, url, baud, on_data, on_closed)

    def open_capture(
        self, source: str, spec: FrameSpec, options: CaptureOptions, on_frame: OnFrame, on_status: OnStatus
    ) -> Capture:
        """An OpenCV source read by the camera grabber."""
        return GrabberCapture(self._ctx, source, spec, options, on_frame, on_status)
