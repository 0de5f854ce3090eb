"""The console's default settings are the ones recorded in default_config.json."""

from __future__ import annotations

import pytest

from tests.default_config import default_settings, plain, snapshot


def test_default_settings_are_the_recorded_ones(monkeypatch: pytest.MonkeyPatch) -> None:
    settings = plain(default_settings("console", monkeypatch))
    assert settings == snapshot("console")["settings"]
