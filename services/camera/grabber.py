"""The grabber's IO loop: open an OpenCV capture, read, stamp, hand frames on; survive the source going away.

On loss (open fails, a read fails or times out) it reports a fault ONCE per outage, releases the capture,
reconnects with exponential backoff and reports OK when a fresh frame arrives. Frames are stamped from the
capture: files by CAP_PROP_POS_MSEC (offset so stamps keep increasing across loops), live sources by the
receipt time. Only frames read from the current, live capture are ever handed on; a frame whose stamp is not
newer than the last one published is dropped by the core.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import cv2

from schemas.messages import CameraFrame
from services.camera.core import FramePublisherCore

log = logging.getLogger(__name__)

Status = Callable[[str, str], None]
"""on_status(state, text) with state "fault" or "ok"."""


@dataclass(frozen=True)
class CaptureOptions:
    """How to open and pace a source."""

    realtime_files: bool = True
    """read video files at their own frame rate (False: as fast as they decode, for tests and replay)"""
    loop_files: bool = True
    open_timeout_s: float = 3.0
    read_timeout_s: float = 3.0
    backoff_initial_s: float = 0.5
    backoff_max_s: float = 10.0


def parse_source(source: str | int) -> str | int:
    """A V4L2 index as int, anything else (file path, rtsp://, http://) as str."""
    if isinstance(source, int):
        return source
    s = source.strip()
    return int(s) if s.isdigit() else s


def is_file_source(source: str | int) -> bool:
    """True if the source is a local video file."""
    return isinstance(source, str) and "://" not in source and Path(source).is_file()


class Grabber:
    """Reads one source until `stop` is set; calls on_frame(CameraFrame) and on_status(state, text)."""

    def __init__(
        self,
        source: str | int,
        core: FramePublisherCore,
        on_frame: Callable[[CameraFrame], None],
        on_status: Status,
        options: CaptureOptions | None = None,
        clock_ns: Callable[[], int] = time.time_ns,
        stop: threading.Event | None = None,
    ) -> None:
        self.source = parse_source(source)
        self.core = core
        self.on_frame = on_frame
        self.on_status = on_status
        self.opt = options or CaptureOptions()
        self.clock_ns = clock_ns
        self.stop = stop or threading.Event()
        self.faulted = False
        self.reconnects = 0
        self.read_errors = 0
        self._last_stamp_ns = 0

    # ---------------------------------------------------------------------------------- capture
    def _open(self) -> cv2.VideoCapture | None:
        src = self.source
        if isinstance(src, int):
            cap = cv2.VideoCapture(src)
        else:
            params = [
                cv2.CAP_PROP_OPEN_TIMEOUT_MSEC,
                int(self.opt.open_timeout_s * 1000),
                cv2.CAP_PROP_READ_TIMEOUT_MSEC,
                int(self.opt.read_timeout_s * 1000),
            ]
            cap = cv2.VideoCapture(src, cv2.CAP_FFMPEG, params)
        if not cap.isOpened():
            cap.release()
            return None
        return cap

    def _fault(self, text: str) -> None:
        if not self.faulted and not self.stop.is_set():
            self.faulted = True
            log.warning("camera %s: %s", self.core.spec.cam_id, text)
            self.on_status("fault", text)

    def _ok(self, text: str) -> None:
        if self.faulted:
            self.faulted = False
            self.on_status("ok", text)

    def _wait(self, seconds: float) -> bool:
        """Sleep unless stopped; True if stopped."""
        return self.stop.wait(seconds)

    # ---------------------------------------------------------------------------------- loop
    def run(self) -> None:
        """Capture until stopped. Never raises for source problems."""
        backoff = self.opt.backoff_initial_s
        is_file = is_file_source(self.source)
        while not self.stop.is_set():
            cap = self._open()
            if cap is None:
                self._fault(f"cannot open source {self.source!r}; retrying in {backoff:.1f} s")
                if self._wait(backoff):
                    return
                backoff = min(backoff * 2, self.opt.backoff_max_s)
                continue
            try:
                got_any = self._read_all(cap, is_file)
            finally:
                cap.release()
            if got_any:
                backoff = self.opt.backoff_initial_s
            if is_file and not self.opt.loop_files:
                self._fault(f"video file {self.source!r} ended")
                return
            if not is_file:
                self.reconnects += 1
                self._fault(f"lost source {self.source!r}; reconnecting in {backoff:.1f} s")
                if self._wait(backoff):
                    return
                backoff = min(backoff * 2, self.opt.backoff_max_s)

    def _read_all(self, cap: cv2.VideoCapture, is_file: bool) -> bool:
        """Read frames from one open capture until it fails or we are stopped; True if any frame was read."""
        got_any = False
        base_ns = max(self.clock_ns(), self._last_stamp_ns + 1)
        base_wall_s = time.monotonic()
        while not self.stop.is_set():
            ok, image = cap.read()
            if not ok or image is None:
                return got_any
            if is_file:
                pos_ms = cap.get(cv2.CAP_PROP_POS_MSEC)
                stamp_ns = base_ns + int(pos_ms * 1e6)
                if self.opt.realtime_files:
                    lag_s = base_wall_s + pos_ms / 1000.0 - time.monotonic()
                    if lag_s > 0 and self._wait(lag_s):
                        return got_any
            else:
                stamp_ns = self.clock_ns()
            got_any = True
            self._ok(f"source {self.source!r} delivering frames")
            try:
                frame = self.core.process(image, stamp_ns)
            except ValueError as exc:
                self.read_errors += 1
                log.warning("camera %s: dropped a frame: %s", self.core.spec.cam_id, exc)
                continue
            if frame is not None:
                self._last_stamp_ns = stamp_ns
                self.on_frame(frame)
        return got_any
