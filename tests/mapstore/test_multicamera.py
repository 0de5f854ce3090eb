"""Many cameras: one table each, a ground point asked of all, and fusion of one target seen by two."""

from __future__ import annotations

import numpy as np
import pytest

from services.mapstore.core import MapStore, fuse_answers
from services.mapstore.storage import SampleStore
from services.mapstore.table import Answer
from sim import mapstore_synthetic as synthetic


@pytest.fixture(scope="module")
def two_cameras(tmp_path_factory):
    cams = [
        synthetic.demo_camera("cam0"),
        synthetic.demo_camera("cam1", position_m=(8.8, 6.8, 3.0), look_at_m=(4.0, 3.0, 0.0)),
    ]
    msgs, _ = synthetic.feed(cams, n=4500, seed=4)
    ms = MapStore(SampleStore(tmp_path_factory.mktemp("two") / "s.db"))
    for k in range(0, len(msgs), 50):
        ms.ingest(msgs[k : k + 50])
    ms.flush()
    ms.refit_due()
    yield ms, cams
    ms.store.close()


def test_each_camera_has_its_own_table(two_cameras):
    ms, _ = two_cameras
    assert sorted(ms.tables) == ["cam0", "cam1"]
    assert ms.store.count("cam0") == ms.tables["cam0"].samples > 1000
    assert ms.store.count("cam1") == ms.tables["cam1"].samples > 1000


def test_a_ground_point_is_asked_of_all_cameras(two_cameras):
    ms, cams = two_cameras
    for x, y in [(4.0, 3.0), (2.0, 4.5), (6.0, 1.5)]:
        seen = ms.locate(x, y)
        assert [s.cam_id for s in seen] == ["cam0", "cam1"]
        for s, cam in zip(seen, cams, strict=True):
            truth, _ = synthetic.project(cam, np.array([[x, y, 0.0]]))
            assert np.hypot(*(np.array(s.pixel) - truth[0])) < 3.0
    assert ms.locate(40.0, 40.0) == []


def test_fusing_two_cameras_beats_either_camera_alone(two_cameras):
    ms, cams = two_cameras
    rng = np.random.default_rng(9)
    pts = np.column_stack([rng.uniform(1.0, 7.0, 300), rng.uniform(1.0, 5.0, 300)])
    px_sigma = 1.5  # a walking person's contact point is noisier than the robot's
    err = {"cam0": [], "cam1": [], "fused": [], "scalar": []}
    for p in pts:
        obs = {}
        for cam in cams:
            uv, ok = synthetic.project(cam, np.array([[p[0], p[1], 0.0]]))
            if ok[0]:
                obs[cam.id] = tuple(uv[0] + rng.normal(0, px_sigma, 2))
        if len(obs) < 2:
            continue
        singles = {c: ms.pixel_to_ground(c, *obs[c]) for c in obs}
        if not all(a.known for a in singles.values()):
            continue
        fused = ms.fuse(obs, pixel_sigma=px_sigma)
        scalar = fuse_answers(list(singles.values()))
        for name, a in [*singles.items(), ("fused", fused), ("scalar", scalar)]:
            err[name].append(float(np.hypot(*(np.array(a.point) - p))))
    assert len(err["fused"]) > 150
    rms = {k: float(np.sqrt(np.mean(np.square(v)))) for k, v in err.items()}
    best_single = min(rms["cam0"], rms["cam1"])
    assert rms["fused"] < 0.85 * best_single, rms
    assert rms["scalar"] <= max(rms["cam0"], rms["cam1"]), rms


def test_inverse_variance_weighting_favours_the_surer_camera():
    a = Answer(True, (0.0, 0.0), 0.01, "fitted")
    b = Answer(True, (1.0, 0.0), 0.03, "fitted")
    f = fuse_answers([a, b])
    assert f.point[0] == pytest.approx(0.1)  # weights 1/0.01² : 1/0.03² = 9 : 1
    assert f.uncertainty == pytest.approx((1 / 0.01**2 + 1 / 0.03**2) ** -0.5)
    assert not fuse_answers([]).known
