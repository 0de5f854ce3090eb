"""The localizer's default settings, and the filter configuration they build, are the recorded ones."""

from __future__ import annotations

import pytest

from services.localizer.particle_filter import profile_config
from tests.default_config import default_settings, plain, snapshot


def test_default_settings_build_the_recorded_filter_config(monkeypatch: pytest.MonkeyPatch) -> None:
    settings = default_settings("localizer", monkeypatch)
    dumped = plain(settings)
    dumped.pop("map_file")
    assert dumped == snapshot("localizer")["settings"]
    assert plain(profile_config(settings.profile, **settings.overrides)) == snapshot("localizer")["core"]
