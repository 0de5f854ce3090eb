"""The grabber's pure core: rate limiting, resizing, colour conversion and encoding into CameraFrame.

No clocks, no IO: the caller passes each captured image with its capture stamp.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from schemas.messages import CameraFrame, PixelFormat


@dataclass(frozen=True)
class FrameSpec:
    """What the published frames look like."""

    cam_id: str
    width: int | None = None
    """output width in pixels; None keeps the source's (height then scales to keep the aspect if None too)"""
    height: int | None = None
    max_rate_hz: float | None = None
    """publish at most this many frames per second of capture time; None publishes every frame"""
    color: bool = True
    jpeg: bool = False
    jpeg_quality: int = 85


class RateLimiter:
    """Passes a stamp only if 1/max_rate_hz has elapsed (capture time) since the last one passed."""

    def __init__(self, max_rate_hz: float | None) -> None:
        if max_rate_hz is not None and max_rate_hz <= 0:
            raise ValueError(f"max_rate_hz must be positive, got {max_rate_hz}")
        # a 2 % slack so that a 30 Hz source limited to 15 Hz passes every other frame despite jitter
        self._period_ns = None if max_rate_hz is None else int(0.98e9 / max_rate_hz)
        self._last_ns: int | None = None

    def accept(self, stamp_ns: int) -> bool:
        """True if a frame stamped `stamp_ns` should be published."""
        if self._last_ns is not None and stamp_ns <= self._last_ns:
            return False  # never publish a frame that is not newer than the last one
        if (
            self._period_ns is not None
            and self._last_ns is not None
            and stamp_ns - self._last_ns < self._period_ns
        ):
            return False
        self._last_ns = stamp_ns
        return True

    def reset(self) -> None:
        """Forget the last stamp (after a reconnect whose stamps restart)."""
        self._last_ns = None


def output_size(spec: FrameSpec, src_w: int, src_h: int) -> tuple[int, int]:
    """The (width, height) of published frames for a source of src_w x src_h pixels."""
    if spec.width and spec.height:
        return spec.width, spec.height
    if spec.width:
        return spec.width, max(1, round(src_h * spec.width / src_w))
    if spec.height:
        return max(1, round(src_w * spec.height / src_h)), spec.height
    return src_w, src_h


def convert_image(image: np.ndarray, spec: FrameSpec) -> np.ndarray:
    """Resize and convert a captured BGR (or grey) image to the spec's size and colour."""
    if image.ndim == 2:
        image = cv2.cvtColor(image, cv2.COLOR_GRAY2BGR) if spec.color else image
    elif not spec.color:
        image = cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
    h, w = image.shape[:2]
    out_w, out_h = output_size(spec, w, h)
    if (out_w, out_h) != (w, h):
        interp = cv2.INTER_AREA if out_w < w else cv2.INTER_LINEAR
        image = cv2.resize(image, (out_w, out_h), interpolation=interp)
    return np.ascontiguousarray(image)


def encode_frame(image: np.ndarray, spec: FrameSpec, seq: int, stamp_ns: int) -> CameraFrame:
    """A CameraFrame of an already converted image (raw pixels or JPEG)."""
    h, w = image.shape[:2]
    if spec.jpeg:
        ok, buf = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, int(spec.jpeg_quality)])
        if not ok:
            raise ValueError("JPEG encoding failed")
        pixels, fmt = buf.tobytes(), PixelFormat.JPEG
    else:
        pixels, fmt = image.tobytes(), (PixelFormat.BGR8 if image.ndim == 3 else PixelFormat.GRAY8)
    return CameraFrame(
        stamp_ns=stamp_ns, cam_id=spec.cam_id, seq=seq, width=w, height=h, pixel_format=fmt, pixels=pixels
    )


def decode_image(frame: CameraFrame) -> np.ndarray:
    """The pixels of a CameraFrame as a numpy image (BGR, HxWx3, or grey, HxW); raises ValueError if bad."""
    if frame.pixel_format is PixelFormat.JPEG:
        img = cv2.imdecode(np.frombuffer(frame.pixels, np.uint8), cv2.IMREAD_UNCHANGED)
        if img is None:
            raise ValueError("JPEG does not decode")
        if img.shape[:2] != (frame.height, frame.width):
            raise ValueError(
                f"JPEG is {img.shape[1]}x{img.shape[0]}, header says {frame.width}x{frame.height}"
            )
        return img
    channels = 3 if frame.pixel_format is PixelFormat.BGR8 else 1
    arr = np.frombuffer(frame.pixels, np.uint8)
    if arr.size != frame.width * frame.height * channels:
        raise ValueError("pixel byte count does not match the header")
    shape = (frame.height, frame.width, 3) if channels == 3 else (frame.height, frame.width)
    return arr.reshape(shape)


class FramePublisherCore:
    """Turns captured (image, stamp) pairs into CameraFrames: rate-limited, resized, encoded, numbered."""

    def __init__(self, spec: FrameSpec) -> None:
        self.spec = spec
        self._limiter = RateLimiter(spec.max_rate_hz)
        self.seq = 0

    def process(self, image: np.ndarray, stamp_ns: int) -> CameraFrame | None:
        """The frame to publish for this capture, or None if the rate limit (or an old stamp) drops it."""
        if image is None or image.size == 0 or image.ndim not in (2, 3):
            raise ValueError("empty or malformed image from the capture")
        if not self._limiter.accept(stamp_ns):
            return None
        frame = encode_frame(convert_image(image, self.spec), self.spec, self.seq, stamp_ns)
        self.seq += 1
        return frame
