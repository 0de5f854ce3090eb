"""The detector's default settings, and the core configuration they build, are the recorded ones."""

from __future__ import annotations

import pytest

from services.detector.adapter import core_config
from tests.default_config import default_settings, plain, snapshot


def test_default_settings_build_the_recorded_core_config(monkeypatch: pytest.MonkeyPatch) -> None:
    settings = default_settings("detector", monkeypatch)
    assert plain(settings) == snapshot("detector")["settings"]
    assert plain(core_config("cam0", settings)) == snapshot("detector")["core"]
