"""The localizer's default settings, and the filter configuration they build, are the recorded ones."""

from __future__ import annotations

import pytest

from services.localizer.adapter import FilterOverrides, Settings, filter_config
from services.localizer.particle_filter import profile_config
from tests.default_config import default_settings, plain, snapshot
from tests.support import REPO

PAPER_MAP = str(REPO / "sim/worlds/paper.map.yaml")


def test_default_settings_build_the_recorded_filter_config(monkeypatch: pytest.MonkeyPatch) -> None:
    settings = default_settings("localizer", monkeypatch, map_file=PAPER_MAP, model="p3dx")
    dumped = plain(settings)
    dumped.pop("map_file")
    dumped["overrides"] = settings.overrides.model_dump(exclude_unset=True)
    assert dumped == snapshot("localizer")["settings"]
    assert plain(filter_config(settings)) == snapshot("localizer")["core"]
    assert plain(profile_config("paper")) == snapshot("localizer")["core_paper"]


def test_overrides_are_the_fields_given_on_top_of_the_profile() -> None:
    settings = Settings(
        map_file=PAPER_MAP, model="p3dx", overrides={"n_particles": 500, "max_incidence_rad": None}
    )
    config = filter_config(settings)
    assert config.n_particles == 500
    assert config.max_incidence_rad is None  # the default profile's 0.87, turned off
    assert config.sonar_set == "all"  # the profile's, not the base default
    assert FilterOverrides.model_fields.keys() == type(config).model_fields.keys()
