"""The mission harness end to end on the lockstep simulator: the services' cores together, against truth."""

from __future__ import annotations

import json
import subprocess

import numpy as np

from sim.evaluation.mission import Mission
from tests.support import REPO, intercept_argv


def test_short_mission_localizes_learns_a_table_and_intercepts_targets(tmp_path):
    report = tmp_path / "mission.png"
    out = subprocess.run(
        intercept_argv(
            "eval", "mission", "--world", "paper", "--wander-minutes", "2", "--targets", "2",
            "--target-timeout-s", "60", "--report", str(report), "--json",
        ),
        cwd=REPO, capture_output=True, text=True, timeout=600,
    )  # fmt: skip
    assert out.returncode == 0, out.stderr[-3000:]
    result = json.loads(out.stdout)
    for name in (
        "success_frac",
        "final_dist_m_median",
        "final_dist_m_p95",
        "coverage_frac",
        "click_err_m_median",
        "wall_s",
        "sim_s",
    ):
        assert name in result, name
    robot = result["per_robot"]["r1"]
    assert robot["converged_at_s"] is not None and robot["converged_at_s"] < 60
    assert robot["track_err_m_median"] < 0.1
    cam = result["per_camera"]["cam0"]
    assert cam["frames_robot_visible"] > 100
    assert cam["robot_pick_rate"] > 0.5, cam
    assert cam["samples"] > 50, cam
    assert 0.05 < result["coverage_frac"] <= 1.0
    assert result["click_err_m_median"] is not None and result["click_err_m_median"] < 0.5
    assert len(result["target_results"]) == 2
    assert all(
        t["outcome"] in ("reached", "rejected", "aborted", "timeout") for t in result["target_results"]
    )
    for t in result["target_results"]:  # a miss says what the camera showed at the clicked pixel instead
        if t["success"]:  # covered by the robot, or by a person standing in front of it
            assert t["seen_at_pixel"] == "robot:r1" or t["seen_at_pixel"].startswith("person:"), t
        assert (t["miss_px"] == 0) == t["success"], t
        assert 0.0 <= t["converged_frac"] <= 1.0 and t["travelled_m"] >= 0.0, t
    assert result["sim_s"] >= 120
    assert report.exists() and report.stat().st_size > 10_000


def test_the_coverage_measure_gives_the_answers_a_client_gets_one_lookup_at_a_time():
    mission = Mission("paper", seed=0)
    mission.run_for(100.0)  # past the detector's training: the table has started
    for method in ("default", "buckets", "fitted"):
        batch = mission.click_errors("cam0", method)["errors"]
        single = mission.click_errors_one_by_one("cam0", method)
        assert np.array_equal(np.isnan(batch), np.isnan(single)), method
        assert np.allclose(batch[~np.isnan(batch)], single[~np.isnan(single)], atol=1e-9), method
    assert np.isfinite(mission.click_errors("cam0", "default")["errors"]).any()
