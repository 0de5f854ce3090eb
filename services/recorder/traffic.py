"""Deployment-like bus traffic for the recorder's bench and tests: N cameras of JPEG frames, M robots'
odometry, sonar and pose, and an occasional event, at the rates of a live deployment.

`schedule()` is pure (offsets from a start, no clock); `TrafficPublisher` puts it on a bus in real time.
"""

from __future__ import annotations

import math
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from schemas.keys import Keys
from schemas.messages import CameraFrame, Event, EventKind, Message, Odometry, PoseEstimate, Sonar
from services.runtime import Bus

CLIP = Path(__file__).resolve().parents[2].parent / "shared" / "data" / "road-cam-640x360.avi"


def jpeg_frames(n: int = 45, width: int = 640, height: int = 480, quality: int = 90) -> list[bytes]:
    """`n` JPEG images of a real road camera (resized), or textured noise when the clip is not there."""
    images: list[np.ndarray] = []
    cap = cv2.VideoCapture(str(CLIP)) if CLIP.is_file() else None
    while cap is not None and len(images) < n:
        ok, img = cap.read()
        if not ok:
            break
        images.append(cv2.resize(img, (width, height)))
    if cap is not None:
        cap.release()
    rng = np.random.default_rng(7)
    while len(images) < n:
        base = cv2.GaussianBlur(rng.integers(0, 255, (height, width, 3), dtype=np.uint8), (9, 9), 0)
        images.append(base)
    return [cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, quality])[1].tobytes() for img in images]


@dataclass(frozen=True)
class Scheduled:
    """One message of a traffic schedule."""

    offset_ns: int
    key: str
    kind: str  # publisher kind: "frame" or "data"
    message: Message


def schedule(
    keys: Keys,
    duration_s: float,
    stamp0_ns: int,
    cams: int = 4,
    robots: int = 2,
    fps: float = 15.0,
    robot_hz: float = 10.0,
    frames: list[bytes] | None = None,
) -> list[Scheduled]:
    """Every message of `duration_s` of traffic, in time order; stamps are `stamp0_ns` + offset."""
    frames = frames or jpeg_frames()
    out: list[Scheduled] = []
    for c in range(cams):
        cam = f"cam{c}"
        n = int(duration_s * fps)
        for i in range(n):
            t = int((i / fps + c * 0.013) * 1e9)  # cameras are not in phase
            frame = CameraFrame(
                stamp_ns=stamp0_ns + t,
                cam_id=cam,
                seq=i,
                width=640,
                height=480,
                pixel_format="jpeg",
                pixels=frames[(i + c) % len(frames)],
            )
            out.append(Scheduled(t, keys.frame(cam), "frame", frame))
    for r in range(robots):
        rid = f"r{r + 1}"
        n = int(duration_s * robot_hz)
        for i in range(n):
            t = int((i / robot_hz + r * 0.031) * 1e9)
            s = stamp0_ns + t
            x, y, th = 1.0 + 0.1 * i / robot_hz, 2.0 + r, math.fmod(0.05 * i, math.pi)
            odom = Odometry(
                stamp_ns=s,
                robot_id=rid,
                x_m=x,
                y_m=y,
                theta_rad=th,
                v_mps=0.1,
                omega_radps=0.05,
                battery_v=12.6,
                motors_enabled=True,
            )
            sonar = Sonar(
                stamp_ns=s,
                robot_id=rid,
                ranges_m={k: 0.5 + 0.1 * ((i + k) % 30) for k in range(8)},
                max_range_m=5.0,
            )
            pose = PoseEstimate(
                stamp_ns=s,
                robot_id=rid,
                map_id="paper",
                x_m=x + 0.01,
                y_m=y - 0.01,
                theta_rad=th,
                covariance=(0.01, 0, 0, 0, 0.01, 0, 0, 0, 0.02),
                converged=True,
                confidence=0.9,
                n_particles=1000,
            )
            out.append(Scheduled(t, keys.odom(rid), "data", odom))
            out.append(Scheduled(t + 1_000_000, keys.sonar(rid), "data", sonar))
            out.append(Scheduled(t + 5_000_000, keys.pose(rid), "data", pose))
    for i in range(int(duration_s)):
        t = int((i + 0.5) * 1e9)
        ev = Event(
            stamp_ns=stamp0_ns + t,
            kind=EventKind.INTRUDER_SEEN,
            severity="warning",
            service="detector",
            instance_id="cam0",
            text=f"intruder {i}",
            cam_id="cam0",
            track_id=i,
            pixel=(320.0, 400.0),
        )
        out.append(Scheduled(t, keys.event(EventKind.INTRUDER_SEEN.value), "data", ev))
    out.sort(key=lambda s: s.offset_ns)
    return out


class TrafficPublisher:
    """Publishes a schedule on a bus in real time from its own thread; remembers what it sent, per key."""

    def __init__(self, bus: Bus, items: list[Scheduled]):
        self.bus = bus
        self.items = items
        self.sent: list[tuple[str, bytes]] = []
        self.late_ns: list[int] = []
        self._thread = threading.Thread(target=self._run, name="traffic", daemon=True)
        self._stop = threading.Event()

    def start(self) -> None:
        """Start publishing."""
        self._thread.start()

    def join(self, timeout_s: float) -> None:
        """Wait for the schedule to finish; raises TimeoutError if it does not."""
        self._thread.join(timeout_s)
        if self._thread.is_alive():
            self._stop.set()
            raise TimeoutError("traffic publisher did not finish")

    def _run(self) -> None:
        pubs = {}
        for item in self.items:
            if item.key not in pubs:
                pubs[item.key] = self.bus.publisher(item.key, type(item.message), item.kind)  # type: ignore[arg-type]
        payloads = [(item.offset_ns, item.key, item.message, item.message.encode()) for item in self.items]
        t0 = time.perf_counter_ns()
        for offset_ns, key, message, payload in payloads:
            if self._stop.is_set():
                return
            due = t0 + offset_ns
            while (wait := due - time.perf_counter_ns()) > 0:
                time.sleep(wait / 1e9)
            self.late_ns.append(time.perf_counter_ns() - due)
            pubs[key].put(message)  # encodes to `payload`: encoding is deterministic
            self.sent.append((key, payload))
