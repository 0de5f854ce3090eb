"""Lane ends: the sweep turns into the neighbouring lane on an arc instead of stopping and turning in place,
pursuit never turns back along a path that folds over itself, and clutter seen to stay put is remembered."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np

from schemas.prior_map import PriorMap
from schemas.robot_model import robot_model
from services.localizer.freespace import distance_to_segments
from services.navigator.core import NavigatorConfig, NavigatorCore
from services.navigator.pursuit import drop_passed
from tests.navigator.kinematic import KinematicRobot, run

ROBOT = robot_model("p3dx")
ROOM = PriorMap(name="room", outline=((0.0, 0.0), (4.0, 0.0), (4.0, 3.0), (0.0, 3.0)))


def test_uturn_arcs_into_the_neighbouring_lane_without_passing_the_lane_end() -> None:
    core = NavigatorCore(ROOM, ROBOT, NavigatorConfig(wander="explore"))
    sweep = core.explorer
    piece0 = np.nonzero(sweep.piece == 0)[0]
    a, b = int(piece0[0]), int(piece0[-1])  # the first lane, swept west to east
    exit_x, lane_y = sweep.samples[b]
    pose = (float(exit_x) - 0.5, float(lane_y), 0.0)
    turn = sweep.uturn(("lane", a, b), pose, 0)
    assert turn is not None
    (kind, a2, b2), path, start, radius = turn
    assert kind == "lane" and sweep.piece[a2] == 1, "into the neighbouring lane"
    assert sweep.samples[b2, 0] < sweep.samples[a2, 0], "the other way"
    pts = np.asarray(path)
    spacing = sweep.samples[a2, 1] - lane_y
    assert radius == spacing / 2
    assert pts[:, 0].max() <= exit_x + 1e-9, "the arc's far point reaches the lane end, not beyond"
    assert distance_to_segments(pts, ROOM.segments()).min() >= sweep.lane_clearance_m - 0.011
    assert math.isclose(start[0], exit_x - radius) and math.isclose(start[1], lane_y)
    assert sweep.swept[a : b + 1].all(), "the lane's end beside the arc counts as swept"


def test_drop_passed_keeps_pursuit_on_the_later_leg_of_a_folded_path() -> None:
    path = [(0.0, 0.0), (2.0, 0.0), (0.0, 0.12)]  # out along y = 0 and back 12 cm beside it
    drop_passed(path, (1.0, 0.07))  # nearer the way back, but the turn is not reached yet
    assert path[0] == (0.0, 0.0)
    drop_passed(path, (1.9, 0.02))  # at the turn
    assert path == [(2.0, 0.0), (0.0, 0.12)]
    drop_passed(path, (1.0, 0.1))
    assert len(path) == 2, "the last leg is kept"


def _turning_in_place_s(config: NavigatorConfig, seconds: float) -> tuple[float, float]:
    core = NavigatorCore(ROOM, ROBOT, config)
    body = KinematicRobot(ROBOT, ROOM, (0.6, 0.35, 0.0))
    turning = 0

    def count(_result) -> bool:  # noqa: ANN001 - StepResult
        nonlocal turning
        turning += abs(body.v) < 0.05 and abs(body.omega) > 0.1
        return False

    run(core, body, seconds, until=count)
    assert body.stalls == 0
    return 0.1 * turning, body.distance_m


def test_uturns_cut_the_time_spent_turning_in_place_at_lane_ends() -> None:
    on = NavigatorConfig(wander="explore")
    off = replace(on, explore=replace(on.explore, uturn=False))
    turning_on, driven_on = _turning_in_place_s(on, 60.0)
    turning_off, driven_off = _turning_in_place_s(off, 60.0)
    assert turning_on < 0.75 * turning_off, (turning_on, turning_off)
    # (The margin was 1 m until session 4: lanes no longer slow for the mapped wall beside them, which
    # helps stop-turn-go as much as U-turns, so the gap narrowed to ~0.6 m in this room; since session 5
    # the turn slows where the wall is close instead of cutting inside the arc, and drives about as far as
    # stop-turn-go while reaching the lane ends: test_uturns_reach_the_lane_ends_by_the_walls_...)
    assert driven_on > driven_off - 0.1, (driven_on, driven_off)


def _board_still_blocks(static_s: float) -> bool:
    config = NavigatorConfig(wander="off", clutter_static_s=static_s)
    core = NavigatorCore(ROOM, ROBOT, config)
    board = np.array([[2.0, 1.65, 2.0, 1.35]])  # 30 cm across the robot's view, not on the map
    body = KinematicRobot(ROBOT, ROOM, (1.2, 1.5, 0.0), extra_segments=board)
    run(core, body, 3.0)  # standing, looking at it
    assert not core._grid_with_clutter(persistent_only=True).is_traversable(np.array([[2.0, 1.5]]))[0]
    body.x, body.y, body.theta = 0.5, 2.6, math.pi / 2  # out of sonar reach of it
    run(core, body, config.clutter_memory_s + 5.0)
    grid = core._grid_with_clutter()
    assert all(t > 3e9 for t, _ in core._clutter), "the board's sightings have left the clutter memory"
    return not grid.is_traversable(np.array([[2.0, 1.5]]))[0]


def test_clutter_seen_to_stay_put_is_remembered_beyond_the_clutter_memory() -> None:
    assert _board_still_blocks(NavigatorConfig().clutter_static_s)
    assert not _board_still_blocks(0.0)


def _sweep_reach(config: NavigatorConfig, seconds: float) -> tuple[float, float, int, int]:
    """(how far short of the west and east lane ends the centre stayed, lane points shut on U-turns,
    stalls)."""
    core = NavigatorCore(ROOM, ROBOT, config)
    body = KinematicRobot(ROBOT, ROOM, (0.6, 0.35, 0.0))
    xs: list[float] = []
    shut = 0
    before = 0
    turning = False

    def track(_result) -> bool:  # noqa: ANN001 - StepResult
        nonlocal shut, before, turning
        xs.append(body.x)
        now = int((core.explorer._blocked_until > 0).sum())
        if turning and now > before:
            shut += now - before
        before, turning = now, core._uturn_start is not None
        return False

    run(core, body, seconds, until=track)
    ends = core.explorer.samples[:, 0]
    return min(xs) - ends.min(), ends.max() - max(xs), shut, body.stalls


def test_uturns_reach_the_lane_ends_by_the_walls_without_shutting_the_next_lane() -> None:
    new = NavigatorConfig(wander="explore")
    old = replace(
        new,
        explore=replace(
            new.explore, uturn_keep_curvature=False, uturn_mapped_disc=False, uturn_mapped_blocks=True
        ),
    )
    west, east, shut, stalls = _sweep_reach(new, 60.0)
    assert stalls == 0
    assert west < 0.03 and east < 0.03, (west, east)
    assert shut == 0, "an empty room: no U-turn shuts a lane"
    west_old, east_old, shut_old, _ = _sweep_reach(old, 60.0)
    # Before session 5 the turn tightened when avoidance slowed it (and the arc's speed cap did too), the
    # corridor's square corners stopped it by the wall, and the wall counted as the lane blocked.
    assert max(west_old, east_old) > max(west, east) + 0.03, (west_old, east_old, west, east)
    assert shut_old > 0
