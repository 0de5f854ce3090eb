"""Pairing by stamp and the gates: bad samples are counted by reason and never stored."""

from __future__ import annotations

import math

import numpy as np
import pytest

from schemas.messages import Detections, Odometry, PoseEstimate, RobotSighting
from services.mapstore.core import CoreConfig, MapStore
from services.mapstore.ingest import IngestConfig
from services.mapstore.storage import SampleStore
from sim import mapstore_synthetic as synthetic

MS = 1_000_000


def pose(
    stamp_ns: int, x: float = 2.0, y: float = 3.0, converged: bool = True, robot: str = "r1"
) -> PoseEstimate:
    return PoseEstimate(
        stamp_ns=stamp_ns,
        robot_id=robot,
        map_id="m",
        x_m=x,
        y_m=y,
        theta_rad=0.0,
        covariance=(1e-4, 0, 0, 0, 1e-4, 0, 0, 0, 1e-3),
        converged=converged,
        confidence=0.8 if converged else 0.1,
        n_particles=300,
    )


def det(stamp_ns: int, u: float = 300.0, v: float = 400.0, confident: bool = True, robot: str | None = "r1"):
    sighting = RobotSighting(track_id=1, robot_id=robot, contact=(u, v), confidence=0.9, confident=confident)
    return Detections(
        stamp_ns=stamp_ns,
        cam_id="cam0",
        frame_seq=1,
        width=640,
        height=480,
        model_state="ready",
        foreground_frac=0.02,
        robot=sighting,
    )


def bad_pixel_det(stamp_ns: int, u: float, v: float) -> Detections:
    """A Detections whose contact holds a value the bus schema would refuse (built around validation)."""
    d = det(stamp_ns)
    s = RobotSighting.model_construct(
        track_id=1, robot_id="r1", contact=(u, v), confidence=0.9, confident=True
    )
    return Detections.model_construct(**{**dict(d), "robot": s})


@pytest.fixture
def store(tmp_path):
    ms = MapStore(SampleStore(tmp_path / "s.db"), CoreConfig(ingest=IngestConfig(max_skew_ns=50 * MS)))
    yield ms
    ms.store.close()


def test_sighting_pairs_with_interpolated_pose_between_stamps(store):
    out = store.ingest([pose(0, x=1.0, y=1.0), det(25 * MS), pose(50 * MS, x=2.0, y=3.0)])
    assert len(out) == 1
    assert out[0].robot_x == pytest.approx(1.5) and out[0].robot_y == pytest.approx(2.0)
    assert store.store.count() == 1


def test_sighting_waits_for_a_later_pose_and_pairs_with_the_nearest(store):
    assert store.ingest([pose(0, x=1.0), det(40 * MS)]) == []  # waiting for a pose at or after 40 ms
    out = store.ingest([pose(200 * MS, x=9.0)])  # later pose beyond the skew: the earlier one is nearest
    assert len(out) == 1 and out[0].robot_x == pytest.approx(1.0)


def test_sighting_without_pose_within_skew_is_rejected(store):
    store.ingest([pose(0), det(100 * MS), pose(200 * MS)])
    assert store.rejections()["no_pose_within_skew"] == 1
    assert store.store.count() == 0


def test_unconverged_pose_is_rejected_and_counted(store):
    store.ingest([pose(0, converged=False), det(0), pose(10 * MS, converged=False)])
    store.ingest([pose(20 * MS), det(30 * MS), pose(40 * MS, converged=False)])  # one of the bracketing poses
    assert store.rejections()["pose_not_converged"] == 2
    assert store.store.count() == 0


def test_unconfident_sighting_is_rejected_and_counted(store):
    store.ingest([pose(0), det(0, confident=False)])
    assert store.rejections()["blob_not_confident"] == 1
    assert store.store.count() == 0


@pytest.mark.parametrize(
    ("u", "v", "reason"),
    [
        (float("nan"), 100.0, "non_finite_pixel"),
        (100.0, float("inf"), "non_finite_pixel"),
        (-1.0, 100.0, "pixel_outside_image"),
        (100.0, 480.0, "pixel_outside_image"),
        (640.5, 10.0, "pixel_outside_image"),
    ],
)
def test_bad_pixels_are_rejected_and_counted(store, u, v, reason):
    store.ingest([pose(0), bad_pixel_det(0, u, v)])
    assert store.rejections()[reason] == 1
    assert store.store.count() == 0


def test_non_finite_pose_is_rejected_and_counted(store):
    p = PoseEstimate.model_construct(**{**dict(pose(0)), "x_m": float("nan")})
    store.ingest([p, det(0)])
    store.flush()  # no later pose comes: the waiting sighting is resolved with what there is
    assert store.rejections()["non_finite_pose"] == 1
    assert store.rejections()["no_pose_within_skew"] == 1  # so the sighting found no usable pose
    assert store.store.count() == 0


def test_sighting_without_robot_id_needs_exactly_one_robot(store):
    store.ingest([pose(0, robot="r1"), pose(0, robot="r2"), det(0, robot=None)])
    assert store.rejections()["robot_ambiguous"] == 1
    assert store.store.count() == 0


def test_image_size_change_is_rejected(store):
    store.ingest([pose(0), det(0)])
    d = det(10 * MS, u=100.0, v=100.0).model_copy(update={"width": 320, "height": 240})
    store.ingest([pose(10 * MS), d])
    assert store.rejections()["image_size_changed"] == 1
    assert store.store.count() == 1


def test_near_edge_shift_moves_samples_to_the_point_the_contact_pixel_sees(tmp_path):
    cam = synthetic.demo_camera()
    msgs, _ = synthetic.feed(cam, n=1500, seed=3, pixel_sigma=0.0, pose_sigma_m=0.0)
    ms = MapStore(SampleStore(tmp_path / "s.db"))
    for k in range(0, len(msgs), 50):
        ms.ingest(msgs[k : k + 50])
    ms.refit_all()
    rows = ms.store.rows("cam0", limit=2000)
    uv = np.array([(r.u, r.v) for r in rows])
    pose = np.array([(r.robot_x, r.robot_y, r.robot_theta) for r in rows])
    seen = synthetic.pixel_to_floor(cam, uv)  # the floor point each contact pixel truly sees
    t = ms.tables["cam0"]
    shifted = t.grounds(uv, pose, np.zeros(len(uv), dtype=np.int64))
    unshifted = np.hypot(*(pose[:, :2] - seen).T)
    assert np.median(unshifted) > 0.2  # the centre is a footprint's half-length or more away
    assert np.median(np.hypot(*(shifted - seen).T)) < 0.01
    assert np.percentile(np.hypot(*(shifted - seen).T), 95) < 0.03
    # The circle model (radius_m) is what a box robot is not: it misses by centimetres.
    circle = pose[:, :2] + 0.25 * t.direction.at_many(uv)[0]
    assert np.median(np.hypot(*(circle - seen).T)) > 0.03
    ms.store.close()


def _odom(stamp_ns: int, x: float, y: float, th: float) -> Odometry:
    return Odometry(stamp_ns=stamp_ns, robot_id="r1", x_m=x, y_m=y, theta_rad=th, v_mps=0.4, omega_radps=0.2)


def test_sparse_poses_are_carried_to_the_sighting_stamp_by_odometry(store):
    # The robot drives a circle; odometry lives in its own frame (turned and shifted), at 10 Hz; the
    # localizer's pose comes at 2.5 Hz. A sighting between poses pairs with the pose carried by odometry.
    def truth(t_s: float) -> tuple[float, float, float]:
        a = 0.2 * t_s
        return 3.0 + 2.0 * math.cos(a), 2.0 + 2.0 * math.sin(a), a + math.pi / 2

    rot, tx, ty = 0.7, 3.0, -2.0

    def odom_frame(p: tuple[float, float, float]) -> tuple[float, float, float]:
        c, s = math.cos(rot), math.sin(rot)
        return c * p[0] - s * p[1] + tx, s * p[0] + c * p[1] + ty, p[2] + rot

    msgs: list = []
    for k in range(0, 30):
        t = k * 0.1
        msgs.append(_odom(int(t * 1e9), *odom_frame(truth(t))))
        if k % 4 == 0:
            x, y, th = truth(t)
            msgs.append(pose(int(t * 1e9), x=x, y=y).model_copy(update={"theta_rad": th}))
    det_t = [0.25, 0.93, 1.51, 2.07]
    out = []
    for t in det_t:  # sightings arrive interleaved, before the odometry that follows them
        i = next(i for i, m in enumerate(msgs) if m.stamp_ns > t * 1e9)
        msgs.insert(i, det(int(t * 1e9)))
    out = store.ingest(msgs)
    assert len(out) == len(det_t)
    for row, t in zip(out, det_t, strict=True):
        x, y, th = truth(t)
        assert math.hypot(row.robot_x - x, row.robot_y - y) < 0.002
        assert abs(math.remainder(row.robot_theta - th, math.tau)) < 0.002
    # Without carrying, the nearest pose would be up to 0.2 s (8 cm of travel) off.
    assert max(abs(r.stamp_ns - r.pose_stamp_ns) for r in out) > 0.1e9


@pytest.mark.parametrize("first", ["poses", "sightings"])
def test_sightings_pair_whichever_stream_arrives_first(tmp_path, first):
    # Two keys, two publishers: the bus keeps each stream's order but not their interleaving.
    msgs, _ = synthetic.feed(synthetic.demo_camera(), n=450, seed=5)
    dets = [m for m in msgs if isinstance(m, Detections)]
    poses = [m for m in msgs if isinstance(m, PoseEstimate)]
    ms = MapStore(SampleStore(tmp_path / "s.db"))
    ordered = poses + dets if first == "poses" else dets + poses
    for k in range(0, len(ordered), 40):
        ms.ingest(ordered[k : k + 40])
    assert ms.accepted == len(dets)
    assert not ms.rejections()
    ms.store.close()


def test_each_robot_seen_in_one_frame_gives_its_own_sample(store):
    r1 = RobotSighting(track_id=1, robot_id="r1", contact=(300.0, 400.0), confidence=0.9, confident=True)
    r2 = RobotSighting(track_id=2, robot_id="r2", contact=(100.0, 200.0), confidence=0.7, confident=True)
    frame = det(25 * MS).model_copy(update={"robot": r1, "robots": (r1, r2)})
    out = store.ingest(
        [
            pose(0, x=1.0, robot="r1"),
            pose(0, x=5.0, robot="r2"),
            frame,
            pose(50 * MS, x=1.0, robot="r1"),
            pose(50 * MS, x=5.0, robot="r2"),
        ]
    )
    assert sorted((s.robot_id, s.u, s.robot_x) for s in out) == [("r1", 300.0, 1.0), ("r2", 100.0, 5.0)]
