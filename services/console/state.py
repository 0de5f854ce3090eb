"""The console's core: the latest of everything an operator looks at, kept in one thread-safe place.

Bus handlers write into it (the worker thread); web requests read snapshots of it (the web server's threads).
No bus, no sockets, no clock: stamps come from the messages.
"""

from __future__ import annotations

import threading
from collections import deque
from dataclasses import dataclass, field

import cv2
import numpy as np

from schemas.messages import (
    CameraFrame,
    CorrespondenceSample,
    Coverage,
    Detections,
    Event,
    Health,
    LookupReply,
    NavigatorState,
    ParticleCloud,
    PixelFormat,
    PoseEstimate,
)

#: Ground cells (metres) in which a camera's accepted samples are counted for the map view.
FLOOR_CELL_M = 0.25


@dataclass
class CameraView:
    """One camera as the operator sees it."""

    cam_id: str
    width: int = 0
    height: int = 0
    seq: int = -1
    stamp_ns: int = 0
    jpeg: bytes = b""
    detections: Detections | None = None
    coverage: Coverage | None = None
    robot_pixels: dict[str, tuple[float, float] | None] = field(default_factory=dict)
    floor_cells: set[tuple[int, int]] = field(default_factory=set)
    frame_cond: threading.Condition = field(default_factory=threading.Condition)


class ConsoleState:
    """Latest frames, detections, poses, navigator states, coverage, health and events."""

    def __init__(self, jpeg_quality: int = 80, event_log: int = 200):
        self.jpeg_quality = jpeg_quality
        self._lock = threading.Lock()
        self.cameras: dict[str, CameraView] = {}
        self.poses: dict[str, PoseEstimate] = {}
        self.particles: dict[str, ParticleCloud] = {}
        self.nav: dict[str, NavigatorState] = {}
        self.health: dict[tuple[str, str], Health] = {}
        self.alive: set[tuple[str, str]] = set()
        self.events: deque[Event] = deque(maxlen=event_log)
        self.frames_encoded = 0

    def camera(self, cam_id: str) -> CameraView:
        """The view of a camera (created on first mention)."""
        with self._lock:
            view = self.cameras.get(cam_id)
            if view is None:
                view = self.cameras[cam_id] = CameraView(cam_id)
            return view

    # ------------------------------------------------------------------ inputs
    def on_frame(self, frame: CameraFrame) -> None:
        """Keep the newest frame of a camera as JPEG (raw frames are encoded once, for every viewer)."""
        view = self.camera(frame.cam_id)
        if frame.seq <= view.seq and frame.stamp_ns <= view.stamp_ns:
            return
        jpeg = frame.pixels if frame.pixel_format is PixelFormat.JPEG else self._encode(frame)
        with view.frame_cond:
            view.width, view.height = frame.width, frame.height
            view.seq, view.stamp_ns, view.jpeg = frame.seq, frame.stamp_ns, jpeg
            view.frame_cond.notify_all()

    def _encode(self, frame: CameraFrame) -> bytes:
        channels = 3 if frame.pixel_format is PixelFormat.BGR8 else 1
        image = np.frombuffer(frame.pixels, np.uint8).reshape(frame.height, frame.width, channels)
        ok, buf = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, self.jpeg_quality])
        if not ok:
            raise ValueError(f"could not encode a frame of {frame.cam_id} as JPEG")
        self.frames_encoded += 1
        return buf.tobytes()

    def on_detections(self, det: Detections) -> None:
        """Keep a camera's newest detections."""
        view = self.camera(det.cam_id)
        with self._lock:
            view.width, view.height = view.width or det.width, view.height or det.height
            view.detections = det

    def on_coverage(self, cov: Coverage) -> None:
        """Keep a camera's newest coverage grid."""
        view = self.camera(cov.cam_id)
        with self._lock:
            view.coverage = cov

    def on_sample(self, sample: CorrespondenceSample) -> None:
        """Count an accepted sample's ground cell: the camera's covered floor on the map."""
        view = self.camera(sample.cam_id)
        cell = (
            int(np.floor(sample.ground[0] / FLOOR_CELL_M)),
            int(np.floor(sample.ground[1] / FLOOR_CELL_M)),
        )
        with self._lock:
            view.floor_cells.add(cell)

    def on_robot_pixel(self, robot_id: str, reply: LookupReply) -> None:
        """Where the mapping store says the robot's estimated position appears in a camera."""
        view = self.camera(reply.cam_id)
        with self._lock:
            view.robot_pixels[robot_id] = reply.point if reply.known else None

    def on_pose(self, pose: PoseEstimate) -> None:
        with self._lock:
            self.poses[pose.robot_id] = pose

    def on_particles(self, cloud: ParticleCloud) -> None:
        with self._lock:
            self.particles[cloud.robot_id] = cloud

    def on_nav(self, nav: NavigatorState) -> None:
        with self._lock:
            self.nav[nav.robot_id] = nav

    def on_health(self, health: Health) -> None:
        with self._lock:
            self.health[(health.service, health.instance_id)] = health

    def on_alive(self, service: str, instance: str, alive: bool) -> None:
        with self._lock:
            (self.alive.add if alive else self.alive.discard)((service, instance))

    def on_event(self, event: Event) -> None:
        with self._lock:
            self.events.append(event)

    # ------------------------------------------------------------------ outputs
    def latest_jpeg(self, cam_id: str, after_seq: int, timeout_s: float) -> tuple[int, bytes] | None:
        """The newest JPEG of a camera newer than `after_seq`, waiting up to `timeout_s`; None if none came."""
        view = self.camera(cam_id)
        with view.frame_cond:
            if view.seq <= after_seq:
                view.frame_cond.wait(timeout_s)
            if view.seq <= after_seq or not view.jpeg:
                return None
            return view.seq, view.jpeg

    def snapshot(self) -> dict:
        """Everything the page shows, as plain JSON-ready data."""
        with self._lock:
            cams = []
            for view in sorted(self.cameras.values(), key=lambda v: v.cam_id):
                det = view.detections
                cov = view.coverage
                cams.append(
                    {
                        "cam_id": view.cam_id,
                        "width": view.width,
                        "height": view.height,
                        "seq": view.seq,
                        "detections": det.model_dump(mode="json") if det else None,
                        "coverage": cov.model_dump(mode="json") if cov else None,
                        "robot_pixels": dict(view.robot_pixels),
                        "floor_cells": sorted(view.floor_cells),
                    }
                )
            services = []
            for service, instance in sorted(self.alive | set(self.health)):
                h = self.health.get((service, instance))
                services.append(
                    {
                        "service": service,
                        "id": instance,
                        "alive": (service, instance) in self.alive,
                        "health": h.model_dump(mode="json") if h else None,
                    }
                )
            return {
                "cameras": cams,
                "poses": {k: v.model_dump(mode="json") for k, v in self.poses.items()},
                "particles": {k: v.particles for k, v in self.particles.items()},
                "nav": {k: v.model_dump(mode="json") for k, v in self.nav.items()},
                "services": services,
                "events": [e.model_dump(mode="json") for e in reversed(self.events)],
                "floor_cell_m": FLOOR_CELL_M,
            }
