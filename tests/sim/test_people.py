"""The people's schedule: they walk their paths at their speed, back and forth or looping, off stage between
passes (a pure function of t; sim/people.py `Pedestrians` adds waiting for robots, tests/sim/test_pedestrians.py)."""

from __future__ import annotations

import math

import pytest

from sim.people import pass_duration_s, people_positions, person_pose, person_position
from sim.world import Person, World


def _world(*people: Person) -> World:
    return World(
        name="people",
        prior_map="unused.map.yaml",
        outline=((0, 0), (10, 0), (10, 10), (0, 10)),
        robots=({"id": "r1"},),
        people=people,
    )


L_PATH = ((1.0, 1.0), (5.0, 1.0), (5.0, 4.0))  # 4 m east, then 3 m north: 7 m


def test_person_is_off_stage_before_start_and_walks_path_at_speed() -> None:
    p = Person(name="a", path=L_PATH, speed_mps=1.0, start_s=2.0, pause_s=5.0)
    assert person_position(p, 1.99) is None
    assert person_position(p, 2.0) == pytest.approx((1.0, 1.0))
    assert person_position(p, 3.0) == pytest.approx((2.0, 1.0))
    assert person_position(p, 2.0 + 5.5) == pytest.approx((5.0, 2.5))
    assert person_position(p, 2.0 + 7.0) == pytest.approx((5.0, 4.0))


def test_person_pauses_off_stage_then_walks_back() -> None:
    p = Person(name="a", path=L_PATH, speed_mps=0.5, start_s=0.0, pause_s=4.0)
    assert pass_duration_s(p) == pytest.approx(14.0)
    assert person_position(p, 14.5) is None
    assert person_position(p, 17.9) is None
    assert person_position(p, 18.0 + 2.0) == pytest.approx((5.0, 3.0))  # 1 m back from the far end
    assert person_position(p, 18.0 + 14.0) == pytest.approx((1.0, 1.0))
    assert person_position(p, 2 * 18.0 + 2.0) == pytest.approx((2.0, 1.0))  # third pass: forward again


def test_looping_person_closes_the_polygon_and_keeps_direction() -> None:
    square = ((0.0, 0.0), (2.0, 0.0), (2.0, 2.0), (0.0, 2.0))
    p = Person(name="a", path=square, speed_mps=1.0, loop=True, pause_s=0.0)
    assert pass_duration_s(p) == pytest.approx(8.0)
    assert person_position(p, 7.0) == pytest.approx((0.0, 1.0))  # on the closing segment
    assert person_position(p, 8.0 + 1.0) == pytest.approx((1.0, 0.0))  # same direction again


def test_positions_change_at_walking_speed_and_are_a_function_of_time() -> None:
    p = Person(name="a", path=((0.0, 0.0), (6.0, 8.0)), speed_mps=1.3, start_s=0.5, pause_s=1.0)
    a, b = person_position(p, 3.0), person_position(p, 3.1)
    assert math.dist(a, b) == pytest.approx(0.13, abs=1e-9)
    assert person_position(p, 3.0) == a
    assert person_position(p, float("nan")) is None


def test_people_positions_covers_every_person_of_the_world() -> None:
    w = _world(
        Person(name="early", path=L_PATH, start_s=0.0),
        Person(name="late", path=L_PATH, start_s=100.0),
    )
    pos = people_positions(w, 1.0)
    assert set(pos) == {"early", "late"}
    assert pos["late"] is None
    assert pos["early"] == pytest.approx((2.1, 1.0))


def test_person_pose_heads_along_the_segment_walked_and_back_on_the_return_pass() -> None:
    p = Person(name="a", path=L_PATH, speed_mps=1.0, start_s=0.0, pause_s=1.0)
    assert person_pose(p, 2.0) == pytest.approx((3.0, 1.0, 0.0))
    assert person_pose(p, 4.0) == pytest.approx((5.0, 1.0, math.pi / 2))  # at the corner: the next segment
    assert person_pose(p, 8.0 + 1.0) == pytest.approx((5.0, 3.0, -math.pi / 2))  # walking back, south
    assert abs(person_pose(p, 8.0 + 5.0)[2]) == pytest.approx(math.pi)  # then west
    assert person_pose(p, 7.5) is None
