"""A table's own error estimate: small on a right table, metres on a table learned from poses 1.5 m off; where
it distrusts itself, no answer is firm."""

from __future__ import annotations

from schemas.messages import Detections, LookupReply, LookupRequest, PoseEstimate
from services.mapstore.core import CoreConfig, MapStore
from services.mapstore.error_estimate import ErrorConfig, ErrorEstimate
from services.mapstore.storage import SampleStore
from services.mapstore.table import TableConfig
from sim import mapstore_synthetic as synthetic


def _ingest(ms: MapStore, msgs: list, refit: bool = True) -> None:
    for k in range(0, len(msgs), 200):
        ms.ingest(msgs[k : k + 200])
    ms.flush()
    if refit:
        ms.refit_all()


def _shifted(msgs: list, dx_m: float) -> list:
    return [m.model_copy(update={"x_m": m.x_m + dx_m}) if isinstance(m, PoseEstimate) else m for m in msgs]


def _robot_pixel(ms: MapStore, ground: tuple[float, float]) -> LookupReply:
    req = LookupRequest(stamp_ns=1, cam_id="cam0", direction="ground_to_pixel", point=ground)
    return ms.lookup(req)


def _seen_pixel(msgs: list) -> tuple[float, float]:
    sightings = [m.robot.contact for m in msgs if isinstance(m, Detections) and m.robot is not None]
    return sightings[len(sightings) // 2]


def _ask(ms: MapStore, cam_id: str, pixel: tuple[float, float]) -> LookupReply:
    return ms.lookup(LookupRequest(stamp_ns=1, cam_id=cam_id, direction="pixel_to_ground", point=pixel))


def test_a_right_table_estimates_centimetres_and_a_wrong_one_metres(tmp_path) -> None:
    cam = synthetic.demo_camera()
    right = MapStore(SampleStore(tmp_path / "right.db", synchronous="NORMAL"), CoreConfig())
    first, _ = synthetic.feed(cam, n=3000, seed=0)
    fresh, _ = synthetic.feed(cam, n=3000, seed=1, t0_ns=10**12)
    _ingest(right, first)
    _ingest(right, fresh, refit=False)
    cov = right.coverage("cam0", 1)
    assert cov.err_est_m_median is not None and cov.err_est_m_median < 0.05, cov.err_est_m_median
    assert len(cov.err_est_m) == cov.cols * cov.rows
    pixel = _seen_pixel(fresh)
    answer = _ask(right, "cam0", pixel)
    assert answer.known and 0 <= answer.err_est_m < 0.05
    assert cov.covered_frac > 0.3

    # Learned from poses 1.5 m off (wrong samples that agree with each other), then seen right: every fresh
    # sighting lies ~1.5 m from what the table says, whether or not the table's gate then turns it away.
    distrusting = CoreConfig(table=TableConfig(distrust_m=0.3))
    wrong = MapStore(SampleStore(tmp_path / "wrong.db", synchronous="NORMAL"), distrusting)
    _ingest(wrong, _shifted(first, 1.5))
    _ingest(wrong, fresh, refit=False)
    estimate = wrong.coverage("cam0", 1).err_est_m_median
    assert estimate is not None and 1.2 < estimate < 1.8, estimate
    answer = _ask(wrong, "cam0", pixel)
    assert answer.err_est_m > 1.2
    assert not answer.known and answer.provisional and answer.uncertainty >= answer.err_est_m
    assert "distrusts" in answer.reason
    truth = _ask(right, "cam0", pixel).point
    assert (
        abs(answer.point[0] - truth[0]) > 1.0
    )  # it still says where its samples put it, as a provisional point
    cov = wrong.coverage("cam0", 1)
    assert cov.covered_frac < right.coverage("cam0", 1).covered_frac  # distrusted cells are not covered
    robot_at = _robot_pixel(wrong, truth)
    assert not robot_at.known  # nor is a predicted robot pixel (the detector would chase the wrong blob)

    # The gate stood aside once most fresh sightings failed it, so they were stored; the refit follows them,
    # and the estimate starts again against the new table.
    wrong.refit_all()
    repaired = _ask(wrong, "cam0", pixel)
    assert repaired.known and abs(repaired.point[0] - truth[0]) < 0.1
    assert repaired.err_est_m is None


def test_a_region_says_nothing_until_it_has_enough_residuals_and_follows_the_newest() -> None:
    est = ErrorEstimate(640, 480, ErrorConfig(region_px=40, window=8, min_residuals=4))
    for _ in range(3):
        est.note(100, 100, 0.02)
    assert est.at(100, 100) is None and est.overall() is None
    est.note(100, 100, 0.02)
    assert abs(est.at(100, 100) - 0.02) < 1e-6 and est.at(300, 300) is None
    for _ in range(8):  # the ring keeps the newest: the table went wrong there
        est.note(110, 90, 2.0)
    assert abs(est.at(100, 100) - 2.0) < 1e-6
    est.note(-1, 5, 9.0)  # outside the image: ignored
    assert abs(est.overall() - 2.0) < 1e-6
