"""The mission's deployment (`intercept eval mission --over-bus`, the simulated sites) names every file its
services need: each service config passes `intercept config check`."""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml

from services.runtime.config_cli import check_manifest
from sim.evaluation.over_bus import deployment
from sim.world import load_world


@pytest.mark.parametrize("world", ["paper", "office", "hall"])
def test_the_mission_deployment_passes_config_check(world: str, tmp_path: Path) -> None:
    manifest, _ = deployment(load_world(world), world, 0, tmp_path)
    path = tmp_path / "manifest.yaml"
    path.write_text(yaml.safe_dump(manifest), encoding="utf-8")
    problems, checked = check_manifest(path)
    assert problems == []
    assert checked == sum(1 for p in manifest["processes"] if "service" in p)
