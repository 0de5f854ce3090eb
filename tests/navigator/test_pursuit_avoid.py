"""Pure pursuit with the robot file's limits, and sonar avoidance, on the kinematic robot."""

from __future__ import annotations

import math

import numpy as np
import pytest

from schemas.messages import EventKind, Sonar
from schemas.robot_model import robot_model
from services.navigator.avoid import AvoidConfig, SonarPicture, avoid
from services.navigator.core import NavigatorConfig, NavigatorCore
from services.navigator.pursuit import Limits, PursuitConfig, VelocityLimiter, pursue
from tests.navigator.kinematic import ROOMS, KinematicRobot, box, run

ROBOT = robot_model("p3dx")


def test_pursuit_converges_to_the_path_end_within_the_robot_limits() -> None:
    limits = Limits.from_robot(ROBOT)
    limiter = VelocityLimiter(limits)
    body = KinematicRobot(ROBOT, ROOMS, (5.0, 0.8, math.pi / 2))
    path = np.array([[5.0, 0.8], [7.0, 1.2], [7.2, 4.0], [5.5, 4.3]])
    cmds = []
    for _ in range(400):
        v, w = pursue((body.x, body.y, body.theta), path, limits, PursuitConfig())
        v, w = limiter.limit(v, w, body.t_ns)
        cmds.append((v, w))
        body.set_command(v, w)
        body.advance(0.1)
    assert math.hypot(body.x - 5.5, body.y - 4.3) < 0.15
    c = np.asarray(cmds)
    assert np.abs(c[:, 0]).max() <= ROBOT.cruise_vel_mps + 1e-9
    assert np.abs(c[:, 1]).max() <= ROBOT.cruise_rot_vel_radps + 1e-9
    assert np.abs(np.diff(c[:, 0])).max() <= ROBOT.trans_accel_mps2 * 0.1 + 1e-9
    assert np.abs(np.diff(c[:, 1])).max() <= ROBOT.rot_accel_radps2 * 0.1 + 1e-9
    assert body.stalls == 0


def test_pursuit_turns_in_place_toward_a_path_behind_the_robot() -> None:
    v, w = pursue(
        (0.0, 0.0, 0.0), np.array([[0.0, 0.0], [-2.0, 0.1]]), Limits.from_robot(ROBOT), PursuitConfig()
    )
    assert v == 0.0 and abs(w) > 0.5


def _sonar(ranges: dict[int, float]) -> Sonar:
    full = {i: ROBOT.sonar_max_range_m for i in range(8)} | ranges
    return Sonar(stamp_ns=1_000_000_000, robot_id="r1", ranges_m=full, max_range_m=ROBOT.sonar_max_range_m)


def _points(ranges: dict[int, float]) -> np.ndarray:
    pic = SonarPicture(ROBOT, AvoidConfig())
    pic.update(_sonar(ranges))
    return pic.points(1_000_000_000)


def test_avoid_stops_for_something_close_dead_ahead() -> None:
    res = avoid(0.4, 0.0, _points({3: 0.2, 4: 0.2}), ROBOT, AvoidConfig(), turn_when_blocked=False)
    assert res.v_mps == pytest.approx(0.0, abs=1e-9) and res.blocked and res.limiting


def test_avoid_slows_for_something_ahead_at_a_stopping_distance() -> None:
    res = avoid(0.4, 0.0, _points({3: 0.5, 4: 0.5}), ROBOT, AvoidConfig(), turn_when_blocked=False)
    assert 0.05 < res.v_mps < 0.4 and not res.blocked
    far = avoid(0.4, 0.0, _points({3: 2.0, 4: 2.0}), ROBOT, AvoidConfig(), turn_when_blocked=False)
    assert far.v_mps == 0.4 and not far.limiting


@pytest.mark.parametrize(("sonar", "away"), [(1, -1.0), (2, -1.0), (5, 1.0), (6, 1.0)])
def test_avoid_turns_away_from_a_close_reading_on_one_side(sonar: int, away: float) -> None:
    res = avoid(0.3, 0.0, _points({sonar: 0.25}), ROBOT, AvoidConfig(), turn_when_blocked=False)
    assert res.omega_radps * away > 0.1, f"sonar {sonar} close: turn {'right' if away < 0 else 'left'}"


def test_avoid_turns_toward_the_open_side_when_shut_and_asked_to() -> None:
    res = avoid(
        0.3, 0.0, _points({2: 0.25, 3: 0.2, 4: 0.3, 5: 1.5}), ROBOT, AvoidConfig(), turn_when_blocked=True
    )
    assert res.v_mps == 0.0 and res.omega_radps < 0  # more room on the right


def test_unmapped_clutter_on_the_path_is_avoided_by_replanning() -> None:
    clutter = box(5.6, 2.0, 6.4, 4.6)  # a cabinet the prior map does not show, across the direct route
    core = NavigatorCore(ROOMS, ROBOT, NavigatorConfig(wander="off"))
    body = KinematicRobot(ROBOT, ROOMS, (4.6, 3.3, 0.0), extra_segments=clutter)
    run(core, body, 0.3)
    from tests.navigator.test_fsm import _give_goal

    _give_goal(core, body, (7.2, 3.3))
    results = run(core, body, 90.0, until=lambda r: EventKind.GOAL_REACHED in [e.kind for e in r.events])
    kinds = [e.kind for r in results for e in r.events]
    assert EventKind.GOAL_REACHED in kinds, kinds
    assert body.stalls == 0
    assert any(r.state.mode.value == "avoid" for r in results)


def test_something_walking_at_the_robot_brakes_it_earlier_than_a_wall() -> None:
    pic = SonarPicture(ROBOT, AvoidConfig())
    closing = 0.0
    gap = 2.0
    for k in range(6):  # the gap shrinks at 1.5 m/s while the robot drives at 0.4 m/s
        stamp = 1_000_000_000 + k * 100_000_000
        pic.update(Sonar(stamp_ns=stamp, robot_id="r1", ranges_m={3: gap, 4: gap}, max_range_m=4.335))
        closing = pic.closing_mps(gap + 0.0, stamp, 0.4, 0.0)
        gap -= 0.15
    assert closing == pytest.approx(1.1, abs=0.1)
    pts = pic.points(stamp)
    still = avoid(0.4, 0.0, pts, ROBOT, AvoidConfig(), turn_when_blocked=False)
    coming = avoid(0.4, 0.0, pts, ROBOT, AvoidConfig(), turn_when_blocked=False, closing_mps=closing)
    assert coming.v_mps < still.v_mps - 0.1


def test_a_wall_approached_at_our_own_speed_is_not_closing() -> None:
    pic = SonarPicture(ROBOT, AvoidConfig())
    gap, closing = 2.0, 1.0
    for k in range(6):
        stamp = 1_000_000_000 + k * 100_000_000
        closing = pic.closing_mps(gap, stamp, 0.4, 0.0)
        gap -= 0.04
    assert closing == pytest.approx(0.0, abs=0.05)


def test_guard_forbids_driving_into_a_close_unmapped_reading_but_allows_backing_off() -> None:
    from services.navigator.avoid import guard

    ahead = np.array([[0.3, 0.05]])  # 9 cm ahead of the bumper
    assert guard(0.3, ahead, ROBOT, AvoidConfig()) == 0.0
    assert guard(-0.1, ahead, ROBOT, AvoidConfig()) == -0.1
    beside_far = np.array([[0.1, 0.6]])
    assert guard(0.3, beside_far, ROBOT, AvoidConfig()) == 0.3


def test_on_a_lane_a_mapped_wall_steers_the_robot_away_only_when_it_is_nearly_touching() -> None:
    lane = AvoidConfig(mapped_influence_m=AvoidConfig().lane_mapped_influence_m)
    pts = _points({1: 0.25})
    mapped = np.ones(len(pts), bool)
    unmapped = avoid(0.3, 0.0, pts, ROBOT, lane, turn_when_blocked=False)
    wall = avoid(0.3, 0.0, pts, ROBOT, lane, turn_when_blocked=False, mapped=mapped)
    off_lane = avoid(0.3, 0.0, pts, ROBOT, AvoidConfig(), turn_when_blocked=False, mapped=mapped)
    assert (
        abs(unmapped.omega_radps) > 0.1 and abs(wall.omega_radps) < 1e-9 and abs(off_lane.omega_radps) > 0.1
    )
    close = _points({2: 0.08})
    touching = avoid(0.3, 0.0, close, ROBOT, lane, turn_when_blocked=False, mapped=np.ones(len(close), bool))
    assert touching.omega_radps < -0.1


def test_a_mapped_wall_by_the_front_corner_leaves_room_to_the_body_circle_with_mapped_disc() -> None:
    # A wall point 0.23 m ahead and 0.24 m to the side: inside the square corridor (2 cm past the front)
    # but 0.23 - sqrt(0.25² - 0.24²) = 0.16 m clear of the 0.25 m body circle.
    pts = np.array([[0.23, 0.24]])
    mapped = np.array([True])
    square = avoid(0.2, 0.0, pts, ROBOT, AvoidConfig(), turn_when_blocked=False, mapped=mapped)
    disc = avoid(0.2, 0.0, pts, ROBOT, AvoidConfig(mapped_disc=True), turn_when_blocked=False, mapped=mapped)
    assert square.v_mps == 0.0 and square.blocked
    assert disc.gap_m > square.gap_m + 0.1
    assert disc.v_mps > 0.05
    # Something the map does not show is still measured to the square corridor.
    clutter = avoid(0.2, 0.0, pts, ROBOT, AvoidConfig(mapped_disc=True), turn_when_blocked=False)
    assert clutter.v_mps == 0.0


def test_map_guard_stops_the_body_swinging_into_a_wall_end_but_lets_it_turn_and_leave() -> None:
    from schemas.prior_map import PriorMap
    from services.navigator.avoid import map_guard
    from services.navigator.grid import face_distance_m

    # A partition from the south wall to (2, 1.5), drawn as a line, built 8 cm thick (counted 6 cm).
    room = PriorMap(
        name="room",
        outline=((0.0, 0.0), (4.0, 0.0), (4.0, 3.0), (0.0, 3.0)),
        walls=(((2.0, 0.0), (2.0, 1.5)),),
    )

    def distance(xy: np.ndarray) -> np.ndarray:
        return face_distance_m(xy, room, 0.06)

    cfg = AvoidConfig()
    # 0.34 m from the partition's end (its face 0.28 m off), heading at it: within 5 cm the body's circle
    # would come nearer than 0.26 m.
    towards = math.atan2(1.5 - 1.82, 2.0 - 2.12)
    pose = (2.12, 1.82, towards)
    assert float(distance(np.array([[2.12, 1.82]]))[0]) > ROBOT.radius_m + cfg.map_guard_m
    assert map_guard(0.3, pose, distance, ROBOT, cfg) == 0.0
    assert map_guard(-0.1, pose, distance, ROBOT, cfg) == -0.1, "backing away from it"
    assert map_guard(0.0, pose, distance, ROBOT, cfg) == 0.0, "turning in place"
    assert map_guard(0.3, (2.12, 1.82, towards + math.pi), distance, ROBOT, cfg) == 0.3, "driving away"
    # Along a lane by the outer wall, 4 cm off it: driving on is not stopped.
    assert map_guard(0.4, (3.0, ROBOT.radius_m + 0.04, 0.0), distance, ROBOT, cfg) == 0.4
    # Off: the same step is taken.
    assert map_guard(0.3, pose, distance, ROBOT, AvoidConfig(map_guard_m=-1.0)) == 0.3
