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
from services.runtime.defaults import default_of

SERVICE = "camera"


class Settings(ServiceSettings):
    """Camera settings: which source to read and what frames to publish."""

    source: str = Field(
        default="http://127.0.0.1:8180/cam/cam0.mjpg",
        description="V4L2 index (0), rtsp:// or http:// URL (MJPEG), or a video file path",
    )
    cam_id: str | None = Field(default=None, description="the camera's id on the bus; null: the instance id")
    width: int | None = Field(
        default=default_of(FrameSpec, "width"),
        gt=0,
        le=8192,
        description="output width; null keeps the source's (or, with height set, keeps the aspect)",
        json_schema_extra={"unit": "px"},
    )
    height: int | None = Field(
        default=default_of(FrameSpec, "height"),
        gt=0,
        le=8192,
        description="output height; null keeps the source's (or, with width set, keeps the aspect)",
        json_schema_extra={"unit": "px"},
    )
    max_rate_hz: float | None = Field(
        default=15.0,
        gt=0,
        description="publish at most this many frames per second of capture time; null: every captured frame",
        json_schema_extra={"unit": "Hz"},
    )
    color: bool = Field(
        default=default_of(FrameSpec, "color"), description="colour (BGR8) frames; false: GRAY8"
    )
    jpeg: bool = Field(
        default=default_of(FrameSpec, "jpeg"),
        description="JPEG pixels (for links between hosts) instead of raw",
    )
    jpeg_quality: int = Field(
        default=default_of(FrameSpec, "jpeg_quality"),
        ge=10,
        le=100,
        description="JPEG quality when jpeg is set",
    )
    realtime_files: bool = Field(
        default=default_of(CaptureOptions, "realtime_files"),
        description="read video files at their own frame rate (false: as fast as they decode)",
    )
    loop_files: bool = Field(
        default=default_of(CaptureOptions, "loop_files"), description="start a video file again at its end"
    )
    open_timeout_s: float = Field(
        default=default_of(CaptureOptions, "open_timeout_s"),
        gt=0,
        description="an open that takes longer than this fails (and is retried)",
        json_schema_extra={"unit": "s"},
    )
    read_timeout_s: float = Field(
        default=default_of(CaptureOptions, "read_timeout_s"),
        gt=0,
        description="a read that takes longer than this fails (the source is reopened)",
        json_schema_extra={"unit": "s"},
    )
    backoff_initial_s: float = Field(
        default=default_of(CaptureOptions, "backoff_initial_s"),
        gt=0,
        description="first wait before reopening a failed source (it doubles on each failed try)",
        json_schema_extra={"unit": "s"},
    )
    backoff_max_s: float = Field(
        default=default_of(CaptureOptions, "backoff_max_s"),
        gt=0,
        description="longest wait before reopening a failed source",
        json_schema_extra={"unit": "s"},
    )


def frame_spec(cam_id: str, s: Settings) -> FrameSpec:
    """What the published frames look like, from the settings."""
    return FrameSpec(
        cam_id=cam_id,
        width=s.width,
        height=s.height,
        max_rate_hz=s.max_rate_hz,
        color=s.color,
        jpeg=s.jpeg,
        jpeg_quality=s.jpeg_quality,
    )


def capture_options(s: Settings) -> CaptureOptions:
    """How the grabber opens and paces the source, from the settings."""
    return CaptureOptions(
        realtime_files=s.realtime_files,
        loop_files=s.loop_files,
        open_timeout_s=s.open_timeout_s,
        read_timeout_s=s.read_timeout_s,
        backoff_initial_s=s.backoff_initial_s,
        backoff_max_s=s.backoff_max_s,
    )


def start(ctx: ServiceContext, settings: Settings) -> None:
    """Open the capture; it stops with the service."""
    cam_id = settings.cam_id or ctx.instance_id
    spec = frame_spec(cam_id, settings)
    pub = ctx.publisher(ctx.keys.frame(cam_id), CameraFrame, kind="frame")

    def on_status(state: str, text: str) -> None:
        if state == "fault":
            ctx.set_status("fault", text)
            ctx.event(EventKind.CAMERA_FAULT, text, severity="warning", cam_id=cam_id)
        else:
            ctx.set_status("ok")
            ctx.event(EventKind.CAMERA_OK, text, cam_id=cam_id)

    options = capture_options(settings)
    capture = ctx.devices.open_capture(settings.source, spec, options, pub.put, on_status)
    ctx.on_stop(capture.close)
