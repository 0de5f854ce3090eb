"""The camera service: `intercept service camera --id cam0 [--config FILE]`.

Reads any OpenCV capture source and publishes CameraFrame on `cam/<cam_id>/frame` (kind "frame": dropped
under congestion). The capture is the context's device (`ctx.devices.open_capture`: live, the grabber's own
thread, grabber.py, publishing frames directly, as zenoh publishers are thread-safe); faults and recoveries
reach the worker thread and become CAMERA_FAULT / CAMERA_OK events.
"""

from __future__ import annotations

from pydantic import Field

from schemas.messages import CameraFrame, EventKind
from services.camera.core import FrameSpec
from services.camera.grabber import CaptureOptions
from services.runtime import ServiceContext, ServiceSettings

SERVICE = "camera"


class Settings(ServiceSettings):
    """Camera settings; env overrides `INTERCEPT_CAMERA_<FIELD>`."""

    source: str = Field(
        default="http://127.0.0.1:8180/cam/cam0.mjpg",
        description="V4L2 index (0), rtsp:// or http:// URL (MJPEG), or a video file path",
    )
    cam_id: str | None = Field(default=None, description="defaults to the instance id")
    width: int | None = Field(
        default=None, gt=0, le=8192, description="output width px; None keeps the source's"
    )
    height: int | None = Field(default=None, gt=0, le=8192)
    max_rate_hz: float | None = Field(default=15.0, gt=0, description="None: every captured frame")
    color: bool = True
    jpeg: bool = Field(default=False, description="JPEG pixels (for links between hosts) instead of raw")
    jpeg_quality: int = Field(default=85, ge=10, le=100)
    realtime_files: bool = True
    loop_files: bool = True
    open_timeout_s: float = Field(default=3.0, gt=0)
    read_timeout_s: float = Field(default=3.0, gt=0)
    backoff_initial_s: float = Field(default=0.5, gt=0)
    backoff_max_s: float = Field(default=10.0, gt=0)


def start(ctx: ServiceContext, settings: Settings) -> None:
    """Open the capture; it stops with the service."""
    cam_id = settings.cam_id or ctx.instance_id
    spec = FrameSpec(
        cam_id=cam_id,
        width=settings.width,
        height=settings.height,
        max_rate_hz=settings.max_rate_hz,
        color=settings.color,
        jpeg=settings.jpeg,
        jpeg_quality=settings.jpeg_quality,
    )
    pub = ctx.publisher(ctx.keys.frame(cam_id), CameraFrame, kind="frame")

    def on_status(state: str, text: str) -> None:
        if state == "fault":
            ctx.set_status("fault", text)
            ctx.event(EventKind.CAMERA_FAULT, text, severity="warning", cam_id=cam_id)
        else:
            ctx.set_status("ok")
            ctx.event(EventKind.CAMERA_OK, text, cam_id=cam_id)

    options = CaptureOptions(
        realtime_files=settings.realtime_files,
        loop_files=settings.loop_files,
        open_timeout_s=settings.open_timeout_s,
        read_timeout_s=settings.read_timeout_s,
        backoff_initial_s=settings.backoff_initial_s,
        backoff_max_s=settings.backoff_max_s,
    )
    capture = ctx.devices.open_capture(settings.source, spec, options, pub.put, on_status)
    ctx.on_stop(capture.close)
