"""The mission harness end to end on the lockstep simulator: the deployed services together, against truth."""

from __future__ import annotations

import json
import subprocess

import numpy as np

from sim.evaluation.mission import judge_arrival
from sim.simulation import Simulation
from sim.truth import label_legend
from sim.world import load_world
from tests.support import REPO, intercept_argv


def test_short_mission_localizes_learns_a_table_and_intercepts_targets(tmp_path):
    report = tmp_path / "mission.png"
    out = subprocess.run(
        intercept_argv(
            "eval", "mission", "--world", "paper", "--wander-minutes", "3", "--targets", "2",
            "--target-timeout-s", "60", "--report", str(report), "--json",
        ),
        cwd=REPO, capture_output=True, text=True, timeout=600,
    )  # fmt: skip
    # 3 minutes: the table of seed 0 starts at ~130 s, when the robot first crosses the camera's view localized.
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
    assert result["sim_s"] >= 180
    assert all(s["errors"] == 0 for s in result["services"].values()), result["services"]
    assert report.exists() and report.stat().st_size > 10_000


def test_a_robot_hidden_behind_another_still_covers_the_clicked_pixel():
    """The judge draws the target's robot alone: the other robot passing in front hides it from the camera
    but does not undo the arrival (as with people); a robot elsewhere does not cover the pixel."""
    world = load_world("office")
    sim, cam = Simulation(world, seed=0), world.cameras[0]
    legend = label_legend(world)
    r1, r2 = sim.robots["r1"], sim.robots["r2"]
    r2.x_m, r2.y_m = cam.look_at_m[0], cam.look_at_m[1]
    toward = np.array(cam.position_m[:2]) - np.array(cam.look_at_m[:2])
    toward /= np.linalg.norm(toward)
    r1.x_m, r1.y_m = map(float, np.array(cam.look_at_m[:2]) + 3.0 * toward)  # out of the way first
    vs, us = np.nonzero(sim.render(cam.id).labels == 2)
    pixel = (float(us[np.argmax(vs)]), float(vs.max()))  # r2's lowest pixel: its near edge on the floor
    assert judge_arrival(sim, legend, "r2", cam.id, pixel) == (True, 0.0, "robot:r2")
    r1.x_m, r1.y_m = map(float, np.array(cam.look_at_m[:2]) + 0.55 * toward)  # r1 just in front of it
    assert judge_arrival(sim, legend, "r2", cam.id, pixel) == (True, 0.0, "robot:r1")
    r2.x_m, r2.y_m = map(float, np.array(cam.look_at_m[:2]) - 2.0 * toward)  # r2 well behind
    covered, miss_px, seen = judge_arrival(sim, legend, "r2", cam.id, pixel)
    assert not covered and miss_px > 0 and seen == "robot:r1"
