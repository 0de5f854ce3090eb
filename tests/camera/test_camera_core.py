"""The grabber's pure core: rate limit, resize, colour, encoding."""

from __future__ import annotations

import numpy as np
import pytest

from schemas.messages import CameraFrame, PixelFormat
from services.camera.core import FramePublisherCore, FrameSpec, RateLimiter, decode_image


def _image(w: int = 64, h: int = 48) -> np.ndarray:
    rng = np.random.default_rng(1)
    return rng.integers(0, 255, (h, w, 3), dtype=np.uint8)


def test_rate_limiter_passes_every_other_frame_of_30hz_at_15hz() -> None:
    lim = RateLimiter(15.0)
    stamps = [int(i * 1e9 / 30) for i in range(30)]
    assert sum(lim.accept(s) for s in stamps) == 15


def test_rate_limiter_never_passes_a_stamp_that_is_not_newer() -> None:
    lim = RateLimiter(None)
    assert lim.accept(100)
    assert not lim.accept(100)
    assert not lim.accept(50)
    assert lim.accept(101)


def test_raw_colour_frame_round_trips_through_the_bus_encoding() -> None:
    core = FramePublisherCore(FrameSpec(cam_id="cam0"))
    img = _image()
    frame = core.process(img, 1_000)
    assert frame is not None and frame.pixel_format is PixelFormat.BGR8
    back = CameraFrame.decode(frame.encode())
    assert np.array_equal(decode_image(back), img)
    assert back.seq == 0 and back.stamp_ns == 1_000


def test_grey_resized_jpeg_frame_has_the_configured_size() -> None:
    core = FramePublisherCore(FrameSpec(cam_id="cam0", width=32, color=False, jpeg=True))
    frame = core.process(_image(64, 48), 5)
    assert frame is not None and frame.pixel_format is PixelFormat.JPEG
    assert (frame.width, frame.height) == (32, 24)
    img = decode_image(CameraFrame.decode(frame.encode()))
    assert img.shape == (24, 32)


def test_sequence_numbers_count_only_published_frames() -> None:
    core = FramePublisherCore(FrameSpec(cam_id="cam0", max_rate_hz=10.0))
    out = [core.process(_image(), int(i * 1e9 / 40)) for i in range(8)]
    assert [f.seq for f in out if f is not None] == [0, 1]


def test_malformed_capture_image_is_refused_with_valueerror() -> None:
    core = FramePublisherCore(FrameSpec(cam_id="cam0"))
    with pytest.raises(ValueError):
        core.process(np.zeros((0, 0), np.uint8), 1)
