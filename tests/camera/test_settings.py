"""The camera's default settings, and the frame spec and capture options they build, are the recorded ones."""

from __future__ import annotations

import pytest

from services.camera.adapter import capture_options, frame_spec
from tests.default_config import default_settings, plain, snapshot


def test_default_settings_build_the_recorded_core_config(monkeypatch: pytest.MonkeyPatch) -> None:
    settings = default_settings("camera", monkeypatch)
    assert plain(settings) == snapshot("camera")["settings"]
    built = {"frame_spec": frame_spec("cam0", settings), "capture_options": capture_options(settings)}
    assert plain(built) == snapshot("camera")["core"]
