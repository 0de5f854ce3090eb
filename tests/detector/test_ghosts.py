"""A detector (re)trained while the robot stood in view: the ghost it leaves is taken into the background at
once, on simulator frames (the case a restarted camera host meets)."""

from __future__ import annotations

import math

import numpy as np

from schemas.messages import Odometry
from services.detector.background import W4Params
from services.detector.core import DetectorConfig, DetectorCore
from services.detector.ghosts import GhostParams, is_ghost, outline_edges
from sim.simulation import Simulation
from sim.world import load_world

FPS, DT_S, TRAIN_S = 10.0, 0.02, 3.0


def _drive_off(ghosts: bool) -> tuple[list[tuple[float, bool]], DetectorCore]:
    """Train with the robot standing still, then drive it straight on for 6 s. Per frame after it is a
    body length away: (time s, whether a blob still covers the start pixel); and the core."""
    sim = Simulation(load_world("paper"), seed=3)
    rid = sim.robot_ids[0]
    core = DetectorCore(
        DetectorConfig(
            cam_id="cam0", robot_ids=(rid,), w4=W4Params(train_s=TRAIN_S), ghosts=GhostParams(enabled=ghosts)
        )
    )
    renderer = sim.renderer("cam0")
    start_xy = np.array([sim.true_pose(rid)[:2]])
    su, sv = renderer.ground_to_pixel(start_xy)[0]
    left: list[tuple[float, bool]] = []
    next_frame_s, last = 0.0, sim.odometry(rid)
    while sim.t_s < TRAIN_S + 6.0:
        moving = sim.t_s > TRAIN_S + 0.5
        sim.set_command(rid, 0.3 if moving else 0.0, 0.0)
        sim.step(DT_S)
        x, y, th = sim.odometry(rid)
        v = math.hypot(x - last[0], y - last[1]) / DT_S
        last = (x, y, th)
        stamp = int(round(sim.t_s * 1e9))
        core.on_odometry(
            Odometry(stamp_ns=stamp, robot_id=rid, x_m=x, y_m=y, theta_rad=th, v_mps=v, omega_radps=0.0)
        )
        if sim.t_s + 1e-9 < next_frame_s:
            continue
        next_frame_s += 1.0 / FPS
        det = core.step(sim.render("cam0").image_bgr, stamp, 0).detections
        away_m = math.hypot(*(np.array(sim.true_pose(rid)[:2]) - start_xy[0]))
        if away_m > 0.6:
            covered = any(
                b.bbox[0] <= su <= b.bbox[0] + b.bbox[2] and b.bbox[1] <= sv <= b.bbox[1] + b.bbox[3]
                for b in det.blobs
            )
            left.append((sim.t_s, covered))
    return left, core


def test_the_ghost_of_a_robot_learned_into_the_background_goes_as_soon_as_it_drives_off() -> None:
    with_test, core = _drive_off(ghosts=True)
    without, _ = _drive_off(ghosts=False)
    assert with_test and without
    assert core.ghosts_absorbed >= 1
    t0 = with_test[0][0]
    assert not any(covered for t, covered in with_test if t > t0 + 1.0), with_test
    # W4 alone keeps it (for absorb_s, a minute): the start pixel stays covered
    assert all(covered for _t, covered in without), without


def test_an_object_against_the_floor_is_not_a_ghost_but_the_floor_it_left_is() -> None:
    floor = np.full((40, 40), 100, np.uint8)
    box = floor.copy()
    box[10:30, 10:30] = 30
    region = np.zeros((40, 40), np.uint8)
    region[10:30, 10:30] = 1
    p = GhostParams()
    assert not is_ghost(*outline_edges(box, floor, region), p)  # the box came: its outline is in the frame
    assert is_ghost(*outline_edges(floor, box, region), p)  # the box went: its outline is in the reference
    assert not is_ghost(*outline_edges(floor, floor + 20, region), p)  # light changed: no outline anywhere
