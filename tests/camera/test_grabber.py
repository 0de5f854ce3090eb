"""The grabber's IO loop on the real clips and on an HTTP MJPEG source that goes away and comes back."""

from __future__ import annotations

import threading
import time
from pathlib import Path

import cv2
import numpy as np
import pytest

from schemas.messages import CameraFrame
from services.camera.core import FramePublisherCore, FrameSpec, decode_image
from services.camera.grabber import CaptureOptions, Grabber
from sim.mjpeg import MjpegServer

DATA = Path(__file__).parents[2].parent / "shared" / "data"
ROAD = DATA / "road-cam-640x360.avi"
HIGHWAY = DATA / "highway-cam-320x240.avi"


def _need(path: Path) -> None:
    if not path.is_file():
        pytest.skip(f"REAL CLIP MISSING: {path} not found; the grabber's file tests did not run")


def _grab_file(path: Path, spec: FrameSpec) -> tuple[list[CameraFrame], list[tuple[str, str]]]:
    frames: list[CameraFrame] = []
    status: list[tuple[str, str]] = []
    g = Grabber(
        str(path),
        FramePublisherCore(spec),
        frames.append,
        lambda s, t: status.append((s, t)),
        CaptureOptions(realtime_files=False, loop_files=False),
    )
    t = threading.Thread(target=g.run, daemon=True)
    t.start()
    t.join(timeout=30)
    assert not t.is_alive(), "grabber did not finish the file"
    return frames, status


def test_grabber_reads_road_clip_with_stamps_from_the_file_position() -> None:
    _need(ROAD)
    frames, status = _grab_file(ROAD, FrameSpec(cam_id="road"))
    assert len(frames) == 374
    assert (frames[0].width, frames[0].height) == (640, 360)
    steps_ms = np.diff([f.stamp_ns for f in frames]) / 1e6
    assert np.all(steps_ms > 0)
    assert np.median(steps_ms) == pytest.approx(1000 / 30, abs=0.5)
    assert status[-1][0] == "fault" and "ended" in status[-1][1]


def test_grabber_reads_highway_clip_resized_grey_jpeg_at_limited_rate() -> None:
    _need(HIGHWAY)
    spec = FrameSpec(cam_id="hw", width=160, color=False, jpeg=True, max_rate_hz=5.0)
    frames, _ = _grab_file(HIGHWAY, spec)
    assert 140 <= len(frames) <= 155  # 748 frames at 25 fps, published at 5 Hz
    img = decode_image(CameraFrame.decode(frames[10].encode()))
    assert img.shape == (120, 160)


def _level_jpeg(level: int) -> bytes:
    img = np.full((96, 128, 3), level, np.uint8)
    return cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, 95])[1].tobytes()


def _wait_for(cond, timeout_s: float) -> bool:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if cond():
            return True
        time.sleep(0.02)
    return False


def test_grabber_survives_mjpeg_source_going_away_and_coming_back_without_stale_frames() -> None:
    server = MjpegServer("127.0.0.1", 0)
    server.start()
    port = server.port
    level = {"v": 40}
    feeding = threading.Event()
    feeding.set()
    done = threading.Event()

    def feed() -> None:
        while not done.is_set():
            if feeding.is_set():
                server.update("cam0", _level_jpeg(level["v"]))
            time.sleep(0.02)

    feeder = threading.Thread(target=feed, daemon=True)
    feeder.start()
    frames: list[tuple[float, CameraFrame]] = []
    status: list[tuple[float, str]] = []
    stop = threading.Event()
    g = Grabber(
        f"http://127.0.0.1:{port}/cam/cam0.mjpg",
        FramePublisherCore(FrameSpec(cam_id="cam0")),
        lambda f: frames.append((time.monotonic(), f)),
        lambda s, t: status.append((time.monotonic(), s)),
        CaptureOptions(open_timeout_s=1.0, read_timeout_s=1.0, backoff_initial_s=0.2, backoff_max_s=0.5),
        stop=stop,
    )
    t = threading.Thread(target=g.run, daemon=True)
    t.start()
    try:
        assert _wait_for(lambda: len(frames) >= 5, 10), "no frames from the MJPEG source"
        feeding.clear()
        server.stop()
        assert _wait_for(lambda: any(s == "fault" for _, s in status), 10), "no fault reported on loss"
        t_fault = next(ts for ts, s in status if s == "fault")
        n_at_fault = len(frames)
        time.sleep(0.8)  # several reconnect attempts against a closed port
        assert len(frames) == n_at_fault, "frames published while the source was gone"
        level["v"] = 200
        server = MjpegServer("127.0.0.1", port)
        server.start()
        feeding.set()
        assert _wait_for(lambda: any(s == "ok" for _, s in status), 15), "no recovery reported"
        assert _wait_for(lambda: len(frames) >= n_at_fault + 5, 10), "frames did not resume"
    finally:
        stop.set()
        done.set()
        server.stop()
        t.join(timeout=10)
    assert [s for _, s in status] == ["fault", "ok"]
    after = [f for ts, f in frames if ts > t_fault]
    levels = [float(decode_image(f).mean()) for f in after]
    assert min(levels) > 150, "a frame from before the outage was published after it"
    stamps = [f.stamp_ns for _, f in frames]
    assert all(b > a for a, b in zip(stamps, stamps[1:], strict=False))
    assert [f.seq for _, f in frames] == list(range(len(frames)))
