"""The camera service as a real process on a real bus: frames from a simulator MJPEG URL, fault and recovery."""

from __future__ import annotations

import threading
import time

import cv2
import numpy as np

from schemas.messages import CameraFrame, Event, EventKind, PixelFormat
from services.camera.core import decode_image
from sim.mjpeg import MjpegServer
from tests.support import wait_for


def _jpeg(level: int) -> bytes:
    return cv2.imencode(".jpg", np.full((120, 160, 3), level, np.uint8))[1].tobytes()


def test_camera_service_publishes_frames_and_reports_source_loss_and_recovery(bus, start_service) -> None:
    server = MjpegServer("127.0.0.1", 0).start()
    port = server.port
    level = {"v": 50}
    done = threading.Event()

    def feed() -> None:
        while not done.is_set():
            server.update("cam7", _jpeg(level["v"]))
            time.sleep(0.03)

    threading.Thread(target=feed, daemon=True).start()
    frames: list[CameraFrame] = []
    events: list[Event] = []
    bus.subscribe(bus.keys.frame("cam7"), CameraFrame, lambda m, _k: frames.append(m))
    bus.subscribe(bus.keys.event("*"), Event, lambda m, _k: events.append(m))
    config = {
        "source": f"http://127.0.0.1:{port}/cam/cam7.mjpg",
        "width": 80,
        "color": False,
        "jpeg": True,
        "max_rate_hz": 10.0,
        "read_timeout_s": 1.0,
        "open_timeout_s": 1.0,
        "backoff_initial_s": 0.2,
        "backoff_max_s": 0.5,
    }
    try:
        start_service("camera", "cam7", config=config)
        wait_for(lambda: len(frames) >= 5, 15, "frames from the camera service")
        f = frames[-1]
        assert f.cam_id == "cam7" and f.pixel_format is PixelFormat.JPEG and (f.width, f.height) == (80, 60)
        assert decode_image(f).shape == (60, 80)
        server.stop()
        wait_for(lambda: any(e.kind is EventKind.CAMERA_FAULT for e in events), 15, "CAMERA_FAULT event")
        level["v"] = 210
        server = MjpegServer("127.0.0.1", port).start()
        wait_for(lambda: any(e.kind is EventKind.CAMERA_OK for e in events), 20, "CAMERA_OK event")
        t_ok = next(e.stamp_ns for e in events if e.kind is EventKind.CAMERA_OK)
        wait_for(lambda: sum(fr.stamp_ns > t_ok for fr in frames) >= 3, 10, "frames after recovery")
    finally:
        done.set()
        server.stop()
    after = [fr for fr in frames if fr.stamp_ns > t_ok]
    assert min(float(decode_image(fr).mean()) for fr in after) > 150  # nothing stale after the outage
    stamps = [fr.stamp_ns for fr in frames]
    assert stamps == sorted(stamps) and len(set(stamps)) == len(stamps)
