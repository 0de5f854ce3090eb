"""What the store says about floor it cannot answer yet: learnable pixels, where the camera saw the robot."""

from __future__ import annotations

import numpy as np

from schemas.messages import LookupRequest
from sim import mapstore_synthetic as synthetic
from tests.mapstore.helpers import fed_store

STRIP = (0.5, 7.5, 2.9, 3.1)  # the robot only ever drove along one line: no fitted table, no n̂


def _ask(ms, direction: str, point: tuple[float, float]):
    return ms.lookup(LookupRequest(stamp_ns=1, cam_id="cam0", direction=direction, point=point))


def test_a_table_learned_along_one_line_names_where_it_saw_the_robot_nearest_the_pixel(tmp_path) -> None:
    ms, cam = fed_store(tmp_path / "s.db", n=600, bounds=STRIP)
    assert not ms.tables["cam0"].direction.known
    uv, truth = synthetic.floor_pixels(cam, 8, (5.0, 5.5, 1.0, 1.3))
    reply = _ask(ms, "pixel_to_ground", (float(uv[0, 0]), float(uv[0, 1])))
    assert not reply.known and reply.learnable and "not learned yet" in reply.reason
    near = np.array(reply.seen_near)
    assert 1 <= len(near) <= 8
    assert np.all(np.abs(near[:, 1] - 3.0) < 0.2)  # on the line the robot drove ...
    assert abs(near[0, 0] - truth[0, 0]) < 1.0  # ... beside the floor the pixel sees, not anywhere on it


def test_ground_lookups_say_whether_the_camera_has_seen_the_robot_near_the_point(tmp_path) -> None:
    ms, _ = fed_store(tmp_path / "s.db", n=600, bounds=STRIP)
    near, far = _ask(ms, "ground_to_pixel", (4.0, 3.5)), _ask(ms, "ground_to_pixel", (4.0, 5.0))
    assert not near.known and near.seen
    assert not far.known and not far.seen


def test_a_bad_query_is_not_learnable(tmp_path) -> None:
    ms, _ = fed_store(tmp_path / "s.db", n=600, bounds=STRIP)
    reply = _ask(ms, "pixel_to_ground", (5000.0, 10.0))
    assert not reply.known and not reply.learnable and reply.seen_near == ()


def test_a_learned_table_is_not_learnable_where_it_answers(tmp_path) -> None:
    ms, cam = fed_store(tmp_path / "s.db", n=3000)
    uv, _ = synthetic.floor_pixels(cam, 40, (3.0, 5.0, 2.0, 4.0))
    reply = _ask(ms, "pixel_to_ground", (float(uv[0, 0]), float(uv[0, 1])))
    assert reply.known and not reply.learnable and reply.seen_near == ()


def test_a_crowded_line_and_two_sparse_strips_beside_it_give_a_fitted_table(tmp_path) -> None:
    # The office corridor: many sightings along its middle before any robot drove across it.
    from services.mapstore.core import CoreConfig, MapStore
    from services.mapstore.storage import SampleStore

    cam = synthetic.demo_camera()
    middle, _ = synthetic.feed(cam, n=1500, seed=3, bounds=STRIP)
    sides = [
        synthetic.feed(cam, n=150, seed=4 + k, bounds=b, t0_ns=(200 + 40 * k) * 10**9)[0]
        for k, b in enumerate([(0.5, 7.5, 2.3, 2.4), (0.5, 7.5, 3.6, 3.7)])
    ]
    ms = MapStore(SampleStore(tmp_path / "s.db"), CoreConfig())
    for msgs in (middle, *sides):
        for k in range(0, len(msgs), 50):
            ms.ingest(msgs[k : k + 50])
    ms.flush()
    ms.refit_all()
    table = ms.tables["cam0"]
    ground = table.reservoir()[0][:, 2:4]
    sample_sigma = float(np.sqrt(np.linalg.eigvalsh(np.cov(ground.T))[0]))
    assert sample_sigma < 0.3  # what the samples' own spread says: "a line"
    assert table.direction.known and table.fitted is not None, table.heldout
    uv, truth = synthetic.floor_pixels(cam, 16, (2.0, 6.0, 2.5, 3.5))
    est, _ = table.pixel_to_ground_many(uv, "fitted")
    err = np.hypot(*(est - truth).T)
    assert np.nanmedian(err) < 0.1
