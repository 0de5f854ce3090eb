"""The W4 background model: the method's test, the D floor, robust training, lighting."""

from __future__ import annotations

import numpy as np

from services.detector.background import W4Background, W4Params, w4_foreground, w4_foreground_as_printed
from services.detector.blobs import BlobExtractor, BlobParams
from tests.detector.clips import clip

ROAD = "road-cam-640x360.avi"
HIGHWAY = "highway-cam-320x240.avi"
ROAD_EMPTY_FRAMES = 40  # the road clip's first ~40 frames show no car (README of the data folder)


def _stamp(i: int, fps: float) -> int:
    return int(round(i * 1e9 / fps))


def _run(frames: np.ndarray, fps: float, params: W4Params) -> tuple[W4Background, list[np.ndarray | None]]:
    bg = W4Background(params)
    return bg, [bg.apply(f, _stamp(i, fps)) for i, f in enumerate(frames)]


def test_w4_test_keeps_pixels_inside_learned_range_which_the_printed_test_marks_foreground() -> None:
    n = np.full((1, 3), 100.0, np.float32)
    m = np.full((1, 3), 140.0, np.float32)
    d = np.full((1, 3), 2.0, np.float32)
    inside = np.array([[120, 100, 140]], np.uint8)  # mid-range and both ends: seen while learning
    far = np.array([[60, 160, 131]], np.uint8)  # below N - kD, above M + kD, inside
    assert not w4_foreground(inside, n, m, d, 4.0).any()
    assert w4_foreground_as_printed(inside, n, m, d, 4.0).all()  # the printed OR flags learned values
    assert w4_foreground(far, n, m, d, 4.0).tolist() == [[True, True, False]]


def test_model_classify_agrees_with_the_w4_test() -> None:
    rng = np.random.default_rng(0)
    frames = rng.integers(90, 110, (12, 20, 30, 3), dtype=np.uint8)
    bg = W4Background(W4Params(normalize=False, shadow_suppression=False, d_floor=2.0))
    bg.train(list(frames[:-1]), list(frames[1:]))
    probe = rng.integers(0, 255, (20, 30, 3), dtype=np.uint8)
    expected = w4_foreground(probe, bg.n, bg.m, bg.d, 4.0)
    got = bg.classify(probe) > 0
    # uint8 rounding of the bounds may move a value sitting exactly on a bound
    assert (got != expected).mean() < 0.01


def test_empty_road_frames_stay_below_a_tenth_of_a_percent_foreground_after_training() -> None:
    frames, fps = clip(ROAD)
    params = W4Params(train_s=30 / fps)
    bg, masks = _run(frames[:ROAD_EMPTY_FRAMES], fps, params)
    ex = BlobExtractor()
    ready = [m for m in masks if m is not None]
    assert bg.ready and len(ready) >= 5
    fracs = [float((ex.clean(m) > 0).mean()) for m in ready]
    assert max(fracs) <= 0.001, fracs


def test_without_a_floor_on_d_compressed_video_floods_empty_frames() -> None:
    frames, fps = clip(ROAD)
    bg, masks = _run(frames[:ROAD_EMPTY_FRAMES], fps, W4Params(train_s=30 / fps, d_floor=0.0))
    raw = [float((m > 0).mean()) for m in masks if m is not None]
    assert float((bg.d == 0).mean()) > 0.2  # most pixels never changed between training frames
    assert np.mean(raw) > 0.01  # ten times the acceptance limit


def test_passing_car_is_one_blob_in_frames_where_it_is_fully_visible() -> None:
    frames, fps = clip(ROAD)
    bg, masks = _run(frames[:104], fps, W4Params(train_s=30 / fps))
    ex = BlobExtractor(BlobParams(min_area_px=100))
    h, w = frames.shape[1:3]
    checked = 0
    for i in range(ROAD_EMPTY_FRAMES, 103):  # a second car enters at the left edge at frame 103
        blobs, _ = ex.extract(ex.clean(masks[i]))
        if not blobs:
            continue
        x, y, bw, bh = blobs[0].bbox
        if x == 0 or y == 0 or x + bw == w or y + bh == h:
            continue  # the car is still entering
        checked += 1
        assert len(blobs) == 1, f"frame {i}: {[b.bbox for b in blobs]}"
        assert blobs[0].area_px > 2000
    assert checked >= 25


def test_busy_highway_training_learns_the_empty_road_where_naive_min_max_does_not() -> None:
    frames, fps = clip(HIGHWAY)
    train = W4Params(train_s=8.0)
    robust, masks = _run(frames[:500], fps, train)
    naive, _ = _run(frames[:220], fps, W4Params(train_s=8.0, stationary_floor=1e6))
    truth = np.median(frames[::3], axis=0)  # the temporal median over the whole clip: the empty motorway
    # 1. the learned median agrees with the whole clip's median background
    assert (np.abs(robust.median - truth).max(axis=2) > 25).mean() < 0.03
    # 2. the learned range N..M stays tight: cars driving through training did not widen it
    wide_robust = ((robust.m - robust.n).max(axis=2) > 40).mean()
    wide_naive = ((naive.m - naive.n).max(axis=2) > 40).mean()
    assert wide_robust < 0.05 and wide_naive > 0.3
    # 3. on later frames traffic is detected and the mask is not flooded
    ex = BlobExtractor()
    later = [ex.clean(m) for m in masks[300:]]
    assert np.mean([len(ex.extract(m)[0]) > 0 for m in later]) > 0.95
    assert np.median([(m > 0).mean() for m in later]) < 0.15


def _textured(seed: int, shape: tuple[int, int] = (120, 160)) -> np.ndarray:
    rng = np.random.default_rng(seed)
    base = rng.integers(60, 190, (shape[0] // 8, shape[1] // 8, 3)).astype(np.float32)
    return np.kron(base, np.ones((8, 8, 1), np.float32))


def _noisy(img: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    return np.clip(img + rng.normal(0, 1.5, img.shape), 0, 255).astype(np.uint8)


def test_global_flicker_is_normalized_away() -> None:
    rng = np.random.default_rng(1)
    scene = _textured(2)
    train = [_noisy(scene, rng) for _ in range(20)]
    flicker = [_noisy(scene * g, rng) for g in (0.85, 1.12, 0.9, 1.15)]
    for normalize, limit in ((True, 0.001), (False, None)):
        bg = W4Background(W4Params(train_s=1.0, normalize=normalize))
        bg.train(train[:-1], train[1:])
        fracs = [float((bg.apply(f, _stamp(25 + i, 20)) > 0).mean()) for i, f in enumerate(flicker)]
        if limit is not None:
            assert max(fracs) <= limit, fracs
        else:
            assert np.mean(fracs) > 0.2, fracs  # the same frames flood without normalization


def test_slow_uneven_lighting_drift_is_absorbed_where_pixels_stay_background() -> None:
    rng = np.random.default_rng(3)
    scene = _textured(4)
    ramp = np.linspace(0.0, 1.0, scene.shape[1], dtype=np.float32)[None, :, None]
    bg = W4Background(W4Params(train_s=1.0, update_tau_s=5.0))
    stale = W4Background(W4Params(train_s=1.0, update_tau_s=1e9))
    fps, n = 10.0, 600  # one minute, the left edge unchanged and the right edge 30 % brighter at the end
    last = {}
    for i in range(n):
        gain = 1.0 + 0.3 * ramp * max(0.0, (i - 20) / (n - 20))
        f = _noisy(scene * gain, rng)
        for name, model in (("update", bg), ("stale", stale)):
            m = model.apply(f, _stamp(i, fps))
            if m is not None:
                last[name] = float((m > 0).mean())
    assert last["update"] < 0.005
    assert last["stale"] > 0.05


def test_an_object_left_in_the_scene_is_absorbed_but_a_protected_robot_box_is_not() -> None:
    rng = np.random.default_rng(5)
    scene = _textured(6)
    bg = W4Background(W4Params(train_s=1.0, absorb_s=2.0))
    fps = 15.0
    fracs = []
    for i in range(int(8 * fps)):
        f = scene.copy()
        if i >= 20:
            f[20:50, 20:50] = (20, 220, 20)  # a box put down after training
            f[60:90, 100:130] = (200, 30, 30)  # the robot, standing still
        m = bg.apply(_noisy(f, rng), _stamp(i, fps))
        bg.protect_boxes = [(100, 60, 30, 30)]
        if m is not None:
            fracs.append((float((m[20:50, 20:50] > 0).mean()), float((m[60:90, 100:130] > 0).mean())))
    assert fracs[10][0] > 0.9  # seen as foreground at first
    assert fracs[-1][0] < 0.05  # absorbed after absorb_s
    assert fracs[-1][1] > 0.9  # the protected robot stays foreground
