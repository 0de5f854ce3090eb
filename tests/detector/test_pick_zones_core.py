"""Which blob is the robot, autonomous zone targets, and the pipeline core end to end on synthetic frames."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from schemas.messages import Odometry
from services.detector.background import W4Params
from services.detector.blobs import BlobFeatures
from services.detector.core import DetectorConfig, DetectorCore
from services.detector.robot_pick import RobotPicker
from services.detector.tracking import Tracker
from services.detector.zones import Zone, ZoneParams, ZoneWatcher

FPS = 15.0


def _blob(u: float, v: float, size: int = 24) -> BlobFeatures:
    half = size / 2
    return BlobFeatures(0, size * size, (int(u - half), int(v - half), size, size), (u, v), (u, v + half))


def _robot_v(t: float) -> float:
    """Drives 2 s, stops 2 s, and so on."""
    return 0.3 if int(t // 2) % 2 == 0 else 0.0


def _run_pick(seconds: float, person_walks: bool, predictions=None):  # noqa: ANN001, ANN202
    tracker, picker = Tracker(), RobotPicker(["r1"])
    ru, pu = 100.0, 400.0
    out = []
    for i in range(int(seconds * FPS)):
        t = i / FPS
        stamp = int(t * 1e9)
        v = _robot_v(t)
        picker.on_odometry("r1", stamp, v, 0.0)
        ru += v * 100 / FPS  # 100 px per metre
        if person_walks:
            pu -= 1.2 * 100 / FPS * (1 if int(t // 3) % 2 == 0 else 0)  # walks 3 s, stands 3 s
        robot_t, person_t = tracker.update([_blob(ru, 200), _blob(pu, 300, 40)], stamp)
        scores, picks = picker.pick([robot_t, person_t], stamp, predictions)
        out.append((robot_t.track_id, person_t.track_id, scores, picks))
    return out


def test_robot_blob_is_picked_over_a_larger_person_from_motion_against_odometry() -> None:
    frames = _run_pick(12.0, person_walks=True)
    robot_id, person_id, scores, picks = frames[-1]
    assert picks[0].track_id == robot_id and picks[0].confident
    assert scores[robot_id] > scores[person_id]
    later = frames[int(4 * FPS) :]
    assert np.mean([f[3][0].track_id == f[0] for f in later]) >= 0.99


def test_without_motion_evidence_the_pick_is_not_confident() -> None:
    tracker, picker = Tracker(), RobotPicker(["r1"])
    for i in range(30):  # no odometry at all
        tracks = tracker.update([_blob(100, 200), _blob(300, 200)], int(i * 1e9 / FPS))
        _, picks = picker.pick(tracks, int(i * 1e9 / FPS))
    assert not picks[0].confident


def test_a_still_blob_beside_a_waiting_robot_earns_no_evidence() -> None:
    """The robot stands still; a blob that never moves (a relit patch, a ghost) agrees with it in every
    frame, which says nothing: it stays unconfirmed, while the robot driving off would have told them apart."""
    tracker, picker = Tracker(), RobotPicker(["r1"])
    for i in range(int(20 * FPS)):
        stamp = int(i * 1e9 / FPS)
        picker.on_odometry("r1", stamp, 0.0, 0.0)
        tracks = tracker.update([_blob(300, 200)], stamp)
        scores, picks = picker.pick(tracks, stamp)
    assert not picks[0].confident and scores[tracks[0].track_id] < 0.5


def test_predicted_pixel_decides_between_two_still_blobs() -> None:
    tracker, picker = Tracker(), RobotPicker(["r1"])
    for i in range(30):
        stamp = int(i * 1e9 / FPS)
        picker.on_odometry("r1", stamp, 0.0, 0.0)
        tracks = tracker.update([_blob(100, 200), _blob(300, 200)], stamp)
        _, picks = picker.pick(tracks, stamp, {"r1": ((302.0, 211.0), 5.0)})
    assert picks[0].track_id == tracks[1].track_id and picks[0].confident


def test_a_prediction_near_no_blob_does_not_take_the_confidence_from_motion_evidence() -> None:
    frames = _run_pick(12.0, person_walks=True, predictions={"r1": ((250.0, 40.0), 6.0)})
    robot_id, _, _, picks = frames[-1]
    assert picks[0].track_id == robot_id and picks[0].confident


def _both_move_with_the_robot(resemblance):  # noqa: ANN001, ANN202
    tracker, picker = Tracker(), RobotPicker(["r1"])
    ru, pu = 100.0, 400.0
    for i in range(int(10 * FPS)):
        t = i / FPS
        stamp = int(t * 1e9)
        v = _robot_v(t)
        picker.on_odometry("r1", stamp, v, 0.0)
        ru += v * 100 / FPS
        pu -= v * 100 / FPS  # the person happens to walk and stop with the robot
        robot_t, person_t = tracker.update([_blob(ru, 200), _blob(pu, 300, 40)], stamp)
        looks = None
        if resemblance is not None:
            looks = {robot_t.track_id: {"r1": resemblance[0]}, person_t.track_id: {"r1": resemblance[1]}}
        _, picks = picker.pick([robot_t, person_t], stamp, None, looks)
    return robot_t.track_id, picks[0]


def test_the_robots_learnt_colours_tell_it_from_a_person_moving_in_step_with_it() -> None:
    _, unsure = _both_move_with_the_robot(None)
    assert not unsure.confident  # motion alone cannot tell them apart
    robot_id, pick = _both_move_with_the_robot((0.9, 0.1))
    assert pick.track_id == robot_id and pick.confident


def _one_blob_driving(  # noqa: ANN202
    robots: dict[str, float], width: int, height: int, top: int = 200, frame: tuple[int, int] | None = None
):
    """One blob moving as the robot drives (_robot_v); `robots`: robot id -> speed factor of its odometry;
    its top row `top`, in a frame of size `frame` (width, height) if given."""
    tracker, picker = Tracker(), RobotPicker(list(robots))
    u = 100.0
    for i in range(int(10 * FPS)):
        t = i / FPS
        stamp = int(t * 1e9)
        v = _robot_v(t)
        for rid, factor in robots.items():
            picker.on_odometry(rid, stamp, v * factor, 0.0)
        u += v * 100 / FPS
        blob = BlobFeatures(
            0, width * height, (int(u), top, width, height), (u, top + height / 2), (u, top + height - 1)
        )
        (track,) = tracker.update([blob], stamp)
        _, picks = picker.pick([track], stamp, frame_size=frame)
    return {p.robot_id: p for p in picks}


def test_a_blob_too_tall_to_be_the_robot_is_never_confident() -> None:
    assert _one_blob_driving({"r1": 1.0}, 30, 24)["r1"].confident
    tall = _one_blob_driving({"r1": 1.0}, 20, 60)["r1"]  # a person walking in step with the robot
    assert not tall.confident and tall.confidence > 0


def test_a_person_who_walked_in_step_with_the_robot_is_not_it_when_their_blob_shrinks() -> None:
    """A tall blob earns no evidence: when the person stops and only their feet and shadow stay foreground
    (a blob of the robot's shape), it does not start out as the robot."""
    tracker, picker = Tracker(), RobotPicker(["r1"])
    u = 100.0
    for i in range(int(12 * FPS)):
        t = i / FPS
        stamp = int(t * 1e9)
        v = _robot_v(t)
        picker.on_odometry("r1", stamp, v if t < 8 else 0.3, 0.0)
        u += v * 100 / FPS if t < 8 else 0.0
        w, h = (20, 60) if t < 8 else (14, 12)
        blob = BlobFeatures(0, w * h, (int(u), 200, w, h), (u, 200 + h / 2), (u, 200 + h - 1))
        (track,) = tracker.update([blob], stamp)
        _, picks = picker.pick([track], stamp)
        if t >= 8:
            assert not picks[0].confident, t


def test_a_blob_cut_by_the_bottom_of_the_image_is_never_confident() -> None:
    """The robot half out of view: the blob's lowest row is the image's last, not where it meets the floor."""
    assert _one_blob_driving({"r1": 1.0}, 30, 24, top=400, frame=(640, 480))["r1"].confident
    cut = _one_blob_driving({"r1": 1.0}, 30, 24, top=480 - 24, frame=(640, 480))["r1"]
    assert not cut.confident and cut.confidence > 0


def test_zone_target_is_raised_after_the_dwell_time_and_follows_the_track() -> None:
    zone = Zone("door", ((0, 0), (200, 0), (200, 200), (0, 200)))
    watcher = ZoneWatcher("cam0", ZoneParams(enabled=True, zones=(zone,), dwell_s=2.0, follow_px=5.0))
    tracker = Tracker()
    raised = []
    for i in range(int(4 * FPS)):
        stamp = int(i * 1e9 / FPS)
        tracks = tracker.update([_blob(50 + i, 100), _blob(500, 100)], stamp)
        for r in watcher.update(tracks, set(), stamp):
            raised.append((i / FPS, r))
    firsts = [r for _, r in raised if r.new]
    assert len(firsts) == 1 and firsts[0].zone == "door"
    t_first = next(t for t, r in raised if r.new)
    assert 2.0 <= t_first <= 2.0 + 2 / FPS
    follows = [r for _, r in raised if not r.new]
    assert follows and all(r.target_id == firsts[0].target_id for r in follows)
    assert follows[-1].pixel[0] > firsts[0].pixel[0] + 10  # the target moved with the track


def test_zone_ignores_the_robot_track_and_is_off_by_default() -> None:
    zone = Zone("all", ((0, 0), (1000, 0), (1000, 1000), (0, 1000)))
    on = ZoneWatcher("cam0", ZoneParams(enabled=True, zones=(zone,), dwell_s=0.5))
    off = ZoneWatcher("cam0", ZoneParams(zones=(zone,), dwell_s=0.5))
    tracker = Tracker()
    for i in range(30):
        stamp = int(i * 1e9 / FPS)
        (t,) = tracker.update([_blob(100, 100)], stamp)
        assert on.update([t], {t.track_id}, stamp) == []
        assert off.update([t], set(), stamp) == []


def _scene(rng: np.random.Generator, robot_u: float | None) -> np.ndarray:
    img = np.full((120, 160, 3), 120, np.float32) + rng.normal(0, 1.5, (120, 160, 3))
    if robot_u is not None:
        img[60:80, int(robot_u) : int(robot_u) + 20] = (30, 40, 200)
    return np.clip(img, 0, 255).astype(np.uint8)


def test_core_learns_then_detects_tracks_and_marks_the_driving_robot() -> None:
    rng = np.random.default_rng(0)
    core = DetectorCore(DetectorConfig(cam_id="cam0", robot_ids=("r1",), w4=W4Params(train_s=1.0)))
    states, last = [], None
    u = 20.0
    for i in range(int(6 * FPS)):
        stamp = int(i * 1e9 / FPS)
        present = i >= 20
        if present:
            u += 0.25 * 100 / FPS
            core.on_odometry(
                Odometry(stamp_ns=stamp, robot_id="r1", x_m=0, y_m=0, theta_rad=0, v_mps=0.25, omega_radps=0)
            )
        last = core.step(_scene(rng, u if present else None), stamp, i)
        states.append(last.detections.model_state)
    assert states[0] == "learning" and states[-1] == "ready"
    det = last.detections
    assert len(det.blobs) == 1 and det.robot is not None and det.robot.confident
    assert det.robot.track_id == det.blobs[0].track_id
    assert abs(det.robot.contact[1] - 79) <= 1
    assert 0 < det.foreground_frac < 0.05


def test_core_refuses_frames_out_of_order_and_relearns_on_a_new_resolution() -> None:
    core = DetectorCore(DetectorConfig(cam_id="cam0", w4=W4Params(train_s=0.2)))
    rng = np.random.default_rng(1)
    for i in range(10):
        core.step(_scene(rng, None), int(i * 1e8), i)
    assert core.background.ready
    with pytest.raises(ValueError):
        core.step(_scene(rng, None), 5, 99)
    res = core.step(np.zeros((60, 80, 3), np.uint8), int(20e8), 100)
    assert res.detections.model_state == "learning"


def test_core_works_on_grey_frames_too() -> None:
    rng = np.random.default_rng(2)
    core = DetectorCore(DetectorConfig(cam_id="cam0", w4=W4Params(train_s=1.0)))
    last = None
    for i in range(40):
        img = _scene(rng, 60.0 if i >= 20 else None)[:, :, 1].copy()
        last = core.step(img, int(i * 1e9 / FPS), i)
    assert last.detections.model_state == "ready"
    assert len(last.detections.blobs) == 1
    assert last.detections.blobs[0].bbox[:2] == (60, 60)


def test_core_relearns_by_itself_when_the_mask_stays_flooded() -> None:
    rng = np.random.default_rng(4)
    core = DetectorCore(DetectorConfig(cam_id="cam0", w4=W4Params(train_s=1.0, normalize=False), flood_s=1.0))
    states = []
    for i in range(int(4 * FPS)):
        img = _scene(rng, None)
        if i >= 20:  # the camera was turned: a different scene
            img = np.ascontiguousarray(img[:, ::-1]) // 3 + np.uint8(150)
        states.append(core.step(img, int(i * 1e9 / FPS), i).detections.model_state)
    assert core.auto_relearns == 1
    assert "learning" in states[25:] and states[-1] == "ready"


def test_blob_count_per_frame_is_capped() -> None:
    from services.detector.blobs import BlobExtractor, BlobParams

    mask = np.zeros((200, 200), np.uint8)
    mask[::20, ::20] = 255
    mask = cv2.dilate(mask, np.ones((11, 11), np.uint8))
    blobs, _ = BlobExtractor(BlobParams(close_ksize=0, min_area_px=10, max_blobs=16)).extract(mask)
    assert len(blobs) == 16
