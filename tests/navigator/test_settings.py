"""The navigator's default settings, and the core configuration they build, are the recorded ones."""

from __future__ import annotations

import pytest

from services.navigator.adapter import core_config
from tests.default_config import default_settings, plain, snapshot
from tests.support import REPO


def test_default_settings_build_the_recorded_core_config(monkeypatch: pytest.MonkeyPatch) -> None:
    paper = str(REPO / "sim/worlds/paper.map.yaml")
    settings = default_settings("navigator", monkeypatch, map_file=paper, model="p3dx")
    dumped = plain(settings)
    dumped.pop("map_file")
    assert dumped == snapshot("navigator")["settings"]
    assert plain(core_config("r1", settings)) == snapshot("navigator")["core"]
