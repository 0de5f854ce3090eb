"""Localizer test fixtures: one range table of the synthetic room per test session."""

from __future__ import annotations

import pytest

from schemas.robot_model import robot_model
from services.localizer.raycast import TableCaster
from tests.localizer.synthetic import ROOM


@pytest.fixture(scope="session")
def room_table(tmp_path_factory: pytest.TempPathFactory) -> TableCaster:
    """A single-ray range table of ROOM (built once, cached in a session directory)."""
    robot = robot_model("p3dx")
    return TableCaster(
        ROOM.segments(),
        ROOM.bounds(),
        robot.sonar_max_range_m,
        res_m=0.05,
        n_theta=256,
        cache_dir=tmp_path_factory.mktemp("raytables"),
    )
