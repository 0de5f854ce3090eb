"""The mission runs what is deployed: each service's own adapter with the manifest's settings, and the same
seed gives the same run."""

from __future__ import annotations

import json
import subprocess

import pytest
import yaml

from sim.evaluation.deployment import MANIFEST
from tests.support import REPO, intercept_argv


def _mission(*args: str) -> dict:
    out = subprocess.run(
        intercept_argv("eval", "mission", "--world", "paper", "--no-report", "--json", *args),
        cwd=REPO, capture_output=True, text=True, timeout=600,
    )  # fmt: skip
    assert out.returncode == 0, out.stderr[-3000:]
    return json.loads(out.stdout)


@pytest.fixture(scope="module")
def short_run() -> dict:
    return _mission("--wander-minutes", "1.5", "--targets", "1", "--target-timeout-s", "30")


def test_the_mission_runs_each_service_with_the_settings_intercept_service_computes_from_the_manifest(
    short_run: dict, tmp_path
) -> None:
    assert short_run["wiring"] == "adapters"
    assert short_run["camera_fps"] == {"cam0": 15.0}  # the world's rate, not a harness default
    manifest = yaml.safe_load(MANIFEST.read_text(encoding="utf-8"))
    by_name = {f"{p['service']}/{p['id']}": p for p in manifest["processes"] if "service" in p}
    services = short_run["services"]
    assert set(services) == set(by_name) - {"console/main"}
    for name, run in services.items():
        # The paper world is the manifest's own: only the mapping store's database is the run's own.
        assert run["overrides"] == (
            {"db_path": run["overrides"].get("db_path")} if name == "mapstore/main" else {}
        )
        service, instance = name.split("/")
        config = tmp_path / f"{service}-{instance}.yaml"
        config.write_text(yaml.safe_dump({**by_name[name].get("config", {}), **run["overrides"]}))
        digest = subprocess.run(
            intercept_argv("service", service, "--id", instance, "--config", str(config), "--settings-digest"),
            cwd=REPO, capture_output=True, text=True, timeout=60,
        )  # fmt: skip
        assert digest.returncode == 0, digest.stderr[-2000:]
        assert digest.stdout.strip() == run["settings_digest"], name


def test_the_same_seed_twice_gives_identical_metrics(short_run: dict) -> None:
    again = _mission("--wander-minutes", "1.5", "--targets", "1", "--target-timeout-s", "30")
    timing = ("wall_s", "sim_over_wall")
    strip = lambda r: {k: v for k, v in r.items() if k not in (*timing, "services")}  # noqa: E731
    assert strip(again) == strip(short_run)
    assert short_run["per_robot"]["r1"]["converged_at_s"] is not None
    assert short_run["per_camera"]["cam0"]["frames_robot_visible"] > 0
