"""What the store says about floor it cannot answer yet: learnable pixels, where the camera saw the robot."""

from __future__ import annotations

import numpy as np

from schemas.messages import LookupRequest
from services.mapstore import synthetic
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
