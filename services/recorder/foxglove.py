"""Foxglove views of our messages: camera frames as `foxglove.CompressedImage`, poses as `foxglove.PoseInFrame`.

Views are derived channels, written next to the original bytes so Foxglove shows images and poses natively.
They are never replayed: replay reads only the original channels.
"""

from __future__ import annotations

import base64
import functools
import json
import math

import cv2
import numpy as np

from schemas.messages import CameraFrame, Message, Odometry, PixelFormat, PoseEstimate, TruthRobot

COMPRESSED_IMAGE = "foxglove.CompressedImage"
POSE_IN_FRAME = "foxglove.PoseInFrame"
JPEG_QUALITY = 90


def _time_schema(what: str) -> dict:
    return {
        "type": "object",
        "title": "time",
        "description": what,
        "properties": {
            "sec": {"type": "integer", "minimum": 0},
            "nsec": {"type": "integer", "minimum": 0, "maximum": 999_999_999},
        },
    }


def _xyz(title: str, names: str) -> dict:
    return {"title": title, "type": "object", "properties": {n: {"type": "number"} for n in names}}


#: JSON Schemas of the Foxglove message types we write (the fields Foxglove reads).
SCHEMAS: dict[str, dict] = {
    COMPRESSED_IMAGE: {
        "title": COMPRESSED_IMAGE,
        "description": "A compressed image",
        "type": "object",
        "properties": {
            "timestamp": _time_schema("Timestamp of image"),
            "frame_id": {"type": "string", "description": "Frame of reference for the image"},
            "data": {"type": "string", "contentEncoding": "base64", "description": "Compressed image data"},
            "format": {"type": "string", "description": "Image format (jpeg)"},
        },
    },
    POSE_IN_FRAME: {
        "title": POSE_IN_FRAME,
        "description": "A timestamped pose for an object or reference frame in 3D space",
        "type": "object",
        "properties": {
            "timestamp": _time_schema("Timestamp of pose"),
            "frame_id": {
                "type": "string",
                "description": "Frame of reference for pose position and orientation",
            },
            "pose": {
                "title": "foxglove.Pose",
                "type": "object",
                "properties": {
                    "position": _xyz("foxglove.Vector3", "xyz"),
                    "orientation": _xyz("foxglove.Quaternion", "xyzw"),
                },
            },
        },
    },
}


@functools.cache
def schema_bytes(name: str) -> bytes:
    """The JSON Schema document of a Foxglove type, as stored in the MCAP schema record."""
    return json.dumps(SCHEMAS[name], sort_keys=True).encode()


def _stamp(stamp_ns: int) -> dict[str, int]:
    sec, nsec = divmod(stamp_ns, 1_000_000_000)
    return {"sec": sec, "nsec": nsec}


def jpeg_bytes(frame: CameraFrame) -> bytes:
    """The frame's image as JPEG: JPEG frames as they are, raw frames encoded (quality `JPEG_QUALITY`)."""
    if frame.pixel_format is PixelFormat.JPEG:
        return frame.pixels
    channels = 3 if frame.pixel_format is PixelFormat.BGR8 else 1
    shape = (frame.height, frame.width, channels) if channels == 3 else (frame.height, frame.width)
    image = np.frombuffer(frame.pixels, dtype=np.uint8).reshape(shape)
    ok, buf = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, JPEG_QUALITY])
    if not ok:
        raise ValueError(f"JPEG encoding of a {frame.width}x{frame.height} frame failed")
    return buf.tobytes()


def compressed_image(frame: CameraFrame) -> bytes:
    """A `foxglove.CompressedImage` JSON message for a camera frame."""
    return json.dumps(
        {
            "timestamp": _stamp(frame.stamp_ns),
            "frame_id": frame.cam_id,
            "data": base64.b64encode(jpeg_bytes(frame)).decode("ascii"),
            "format": "jpeg",
        }
    ).encode()


def pose_in_frame(stamp_ns: int, frame_id: str, x_m: float, y_m: float, theta_rad: float) -> bytes:
    """A `foxglove.PoseInFrame` JSON message for a planar pose (z = 0, yaw = theta)."""
    half = theta_rad / 2.0
    return json.dumps(
        {
            "timestamp": _stamp(stamp_ns),
            "frame_id": frame_id,
            "pose": {
                "position": {"x": x_m, "y": y_m, "z": 0.0},
                "orientation": {"x": 0.0, "y": 0.0, "z": math.sin(half), "w": math.cos(half)},
            },
        }
    ).encode()


def views(message: Message) -> list[tuple[str, str, bytes]]:
    """The Foxglove views of one message: (topic suffix, Foxglove type, JSON payload); empty if none."""
    if isinstance(message, CameraFrame):
        return [("image", COMPRESSED_IMAGE, compressed_image(message))]
    if isinstance(message, PoseEstimate):
        pose = pose_in_frame(message.stamp_ns, message.map_id, message.x_m, message.y_m, message.theta_rad)
        return [("pose", POSE_IN_FRAME, pose)]
    if isinstance(message, Odometry):
        frame_id = f"{message.robot_id}/odom"
        return [
            (
                "pose",
                POSE_IN_FRAME,
                pose_in_frame(message.stamp_ns, frame_id, message.x_m, message.y_m, message.theta_rad),
            )
        ]
    if isinstance(message, TruthRobot):
        return [
            (
                "pose",
                POSE_IN_FRAME,
                pose_in_frame(message.stamp_ns, "world", message.x_m, message.y_m, message.theta_rad),
            )
        ]
    return []
