"""Both lookup methods against a known camera (distortion, tilt) on held-out floor pixels."""

from __future__ import annotations

import numpy as np
import pytest

from schemas.messages import LookupRequest
from services.mapstore.direction import Footprint
from sim import mapstore_synthetic as synthetic
from tests.mapstore.helpers import click_errors, fed_store


@pytest.fixture(scope="module")
def clean(tmp_path_factory):
    ms, cam = fed_store(tmp_path_factory.mktemp("clean") / "s.db")
    yield ms, cam
    ms.store.close()


@pytest.fixture(scope="module")
def wrong_blobs(tmp_path_factory):
    ms, cam = fed_store(tmp_path_factory.mktemp("wrong") / "s.db", wrong_frac=0.10, seed=2)
    yield ms, cam
    ms.store.close()


def test_fitted_table_is_accurate_to_centimetres_on_floor_pixels(clean):
    ms, cam = clean
    err, answered = click_errors(ms, cam, "fitted")
    assert answered > 0.6
    assert np.median(err) < 0.02
    assert np.percentile(err, 95) < 0.05


def test_bucket_table_answers_near_samples_with_the_published_averaging(clean):
    ms, cam = clean
    err, answered = click_errors(ms, cam, "buckets")
    assert answered > 0.6
    # The 20 px disc average is biased where samples are sparse and one-sided; it is still a usable table.
    assert np.median(err) < 0.2


def test_default_method_is_chosen_by_held_out_error(clean):
    ms, _ = clean
    h = ms.tables["cam0"].heldout
    assert h["default"] == (
        "fitted" if h["fitted_heldout_median_m"] <= h["buckets_heldout_median_m"] else "buckets"
    )
    assert ms.tables["cam0"].default_method == h["default"]


def test_fitted_table_survives_ten_percent_wrong_blobs(wrong_blobs):
    ms, cam = wrong_blobs
    assert ms.rejections().total() == 0  # wrong blobs pass the gates: only the robust fit can catch them
    err, _ = click_errors(ms, cam, "fitted")
    assert np.median(err) < 0.02
    assert np.percentile(err, 95) < 0.06


def test_uncertainty_grows_with_the_actual_error(clean):
    ms, cam = clean
    uv, truth = synthetic.floor_pixels(cam, 8)
    est, sigma = ms.tables["cam0"].pixel_to_ground_many(uv, "fitted")
    err = np.hypot(*(est - truth).T)
    ok = np.isfinite(err)
    assert np.all(sigma[ok] > 0)
    # A 1-sigma that covers the error most of the time (it includes the samples' own noise: conservative).
    assert np.mean(err[ok] <= 2 * sigma[ok]) > 0.9


def test_ground_to_pixel_finds_where_the_robot_contact_appears(clean):
    ms, cam = clean
    rng = np.random.default_rng(5)
    pts = np.column_stack([rng.uniform(1, 7, 200), rng.uniform(1, 5, 200)])
    uv_true, ok = synthetic.project(cam, np.column_stack([pts, np.zeros(len(pts))]))
    errs = []
    for (x, y), p, good in zip(pts, uv_true, ok, strict=True):
        a = ms.ground_to_pixel("cam0", x, y, "fitted")
        if good and a.known:
            errs.append(np.hypot(a.point[0] - p[0], a.point[1] - p[1]))
    assert len(errs) > 100
    assert np.median(errs) < 1.5


def test_lookups_outside_the_wandered_area_are_unknown(tmp_path):
    # The robot only wanders the left half of the room; the right half is seen but never visited.
    ms, cam = fed_store(tmp_path / "s.db", n=3000, bounds=(0.3, 3.5, 0.3, 5.7))
    uv, truth = synthetic.floor_pixels(cam, 8)
    far = truth[:, 0] > 4.5  # at least 1 m beyond every sample's ground point
    assert far.sum() > 200
    for method in ("fitted", "buckets"):
        est, _ = ms.tables["cam0"].pixel_to_ground_many(uv[far], method)
        assert np.isnan(est).all(), method
        a = ms.pixel_to_ground("cam0", float(uv[far][0, 0]), float(uv[far][0, 1]), method)
        assert not a.known and a.reason
        assert (a.point is None) != a.provisional  # at most a provisional extrapolation, flagged as such
    assert not ms.ground_to_pixel("cam0", 6.5, 3.0).known
    # What it does answer is no guess: errors stay small everywhere it answers.
    err, _ = click_errors(ms, cam, "fitted")
    assert np.percentile(err, 99) < 0.08
    ms.store.close()


def test_provisional_answers_beyond_the_wandered_area_carry_an_honest_uncertainty(tmp_path):
    # Wandered only in x < 3.5 m: beyond it the fitted table extrapolates, flagged provisional, with a
    # 1-sigma that grows with the distance from the covered region.
    ms, cam = fed_store(tmp_path / "s.db", n=3000, bounds=(0.3, 3.5, 0.3, 5.7))
    uv, truth = synthetic.floor_pixels(cam, 8)
    rows = []
    for (u, v), (x, y) in zip(uv, truth, strict=True):
        a = ms.pixel_to_ground("cam0", float(u), float(v))
        if a.provisional:
            assert not a.known and a.point is not None and "provisional" in a.reason
            rows.append((x, float(np.hypot(a.point[0] - x, a.point[1] - y)), float(a.uncertainty)))
    r = np.array(rows)
    assert len(r) > 200
    near, far = r[r[:, 0] < 4.5], r[r[:, 0] > 5.5]
    assert np.median(near[:, 1]) < 0.1  # within a metre of the samples: good enough to drive to
    assert np.median(far[:, 2]) > 2 * np.median(near[:, 2])  # the uncertainty grows with the distance
    assert np.mean(r[:, 1] < 3 * r[:, 2]) > 0.95  # and covers the true error
    ms.store.close()


def test_too_few_samples_give_unknown_not_a_guess(tmp_path):
    ms, _ = fed_store(tmp_path / "s.db", n=10)
    a = ms.pixel_to_ground("cam0", 320, 400)
    assert not a.known and "not learned" in a.reason
    assert not ms.pixel_to_ground("nocam", 1, 1).known
    ms.store.close()


def test_robot_pose_to_pixel_finds_its_contact_pixel_not_its_centre(clean):
    ms, cam = clean
    rng = np.random.default_rng(6)
    poses = np.column_stack([rng.uniform(1.5, 6.5, 100), rng.uniform(1.5, 4.5, 100), rng.uniform(-3, 3, 100)])
    truth, ok = synthetic.contact_pixels(cam, poses, Footprint())
    near, centre = [], []
    for (x, y, th), t, good in zip(poses, truth, ok, strict=True):
        req = LookupRequest(
            stamp_ns=1, cam_id="cam0", direction="ground_to_pixel", point=(x, y), robot_heading_rad=th
        )
        a = ms.lookup(req)
        b = ms.ground_to_pixel("cam0", x, y)
        if good and a.known and b.known:
            near.append(np.hypot(a.point[0] - t[0], a.point[1] - t[1]))
            centre.append(np.hypot(b.point[0] - t[0], b.point[1] - t[1]))
    assert len(near) > 50
    assert np.median(near) < 1.5
    assert np.median(centre) > 5.0  # asking with the centre would miss the robot's contact by many pixels


def test_samples_outside_the_covered_area_trigger_a_refit_before_the_growth_rule(tmp_path):
    ms, cam = fed_store(tmp_path / "s.db", n=3000, bounds=(0.3, 3.5, 0.3, 5.7))
    table = ms.tables["cam0"]
    assert not table.refit_due()
    inside, _ = synthetic.feed(cam, n=40, seed=7, bounds=(1.0, 3.0, 1.0, 5.0), t0_ns=400 * 10**9)
    ms.ingest(inside)
    ms.flush()
    assert not table.refit_due()  # 40 new samples where the table answers already: not worth a refit
    beyond, _ = synthetic.feed(cam, n=200, seed=8, bounds=(5.0, 7.0, 1.0, 5.0), t0_ns=500 * 10**9)
    ms.ingest(beyond)
    ms.flush()
    assert (
        table.samples < 3300 and table.refit_due()
    )  # well under the 10 % growth rule, but they extend the covered area
    far_pixel = synthetic.floor_pixels(cam, 8, (5.5, 6.5, 2.0, 4.0))[0][0]
    assert not ms.pixel_to_ground("cam0", *map(float, far_pixel)).known
    ms.refit_due()
    assert ms.pixel_to_ground("cam0", *map(float, far_pixel)).known
    ms.store.close()


def test_samples_along_one_line_give_no_fitted_table_only_local_bucket_answers(tmp_path):
    # The robot drove one straight corridor line: a homography would be free across it.
    ms, cam = fed_store(tmp_path / "s.db", n=600, bounds=(1.0, 7.0, 2.95, 3.05))
    table = ms.tables["cam0"]
    assert table.fitted is None and "a line" in str(table.heldout)
    off_line = synthetic.floor_pixels(cam, 8, (2.0, 6.0, 4.5, 5.5))[0]
    assert not any(ms.pixel_to_ground("cam0", float(u), float(v)).known for u, v in off_line[:50])
    ms.store.close()


def test_a_checked_table_turns_away_wrong_blobs_and_keeps_the_robots_samples(tmp_path):
    ms, cam = fed_store(tmp_path / "s.db", n=3000)
    table = ms.tables["cam0"]
    assert table.default_method == "fitted"
    before = table.samples
    clean, _ = synthetic.feed(cam, n=600, seed=11, t0_ns=400 * 10**9)
    ms.ingest(clean)
    ms.flush()
    kept_clean = table.samples - before
    assert ms.rejections()["inconsistent_with_table"] <= 0.01 * kept_clean  # the robot's own samples pass
    before = table.samples
    dirty, _ = synthetic.feed(cam, n=600, seed=11, wrong_frac=0.3, t0_ns=800 * 10**9)
    ms.ingest(dirty)
    ms.flush()
    turned_away = ms.rejections()["inconsistent_with_table"]
    # The same wander as `clean`, 30 % of its sightings replaced by random floor pixels: those are refused
    # (bar the few that land within the allowance of the right point), the rest are kept.
    assert 0.2 * kept_clean < turned_away < 0.32 * kept_clean
    assert table.samples - before >= 0.68 * kept_clean
    ms.store.close()
