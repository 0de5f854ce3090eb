"""Lane sweep: lanes span the floor close to the walls, a sweep covers an empty room fast, and sonar readings
the map explains are placed on the mapped wall (so a wall beside a lane does not slow the robot)."""

from __future__ import annotations

import math

import numpy as np
from scipy.spatial import cKDTree

from schemas.messages import Sonar
from schemas.prior_map import PriorMap
from schemas.robot_model import robot_model
from services.localizer.freespace import distance_to_segments
from services.navigator.avoid import AvoidConfig, SonarPicture, avoid
from services.navigator.core import NavigatorConfig, NavigatorCore
from services.navigator.grid import rasterize
from services.navigator.sonar_model import explain
from services.navigator.sweep import lay_lanes
from services.navigator.wander import WanderConfig
from tests.navigator.kinematic import KinematicRobot, run

ROBOT = robot_model("p3dx")
ROOM = PriorMap(name="room", outline=((0.0, 0.0), (4.0, 0.0), (4.0, 3.0), (0.0, 3.0)))


def test_grid_clearance_is_the_exact_distance_to_the_walls() -> None:
    grid = rasterize(ROOM, 0.1, 0.35)
    pts = np.array([[0.35, 1.45], [1.95, 0.45], [2.05, 1.55]])
    assert np.allclose(grid.clearance_at(pts), [0.35, 0.45, 1.45])
    assert (
        grid.is_traversable(np.array([[0.35, 1.5]]))[0]
        and not grid.is_traversable(np.array([[0.25, 1.5]]))[0]
    )


def test_lanes_span_the_room_at_the_lane_clearance_and_spacing() -> None:
    config = WanderConfig()
    clearance = ROBOT.radius_m + config.lane_margin_m
    grid = rasterize(ROOM, 0.1, clearance)
    samples, piece = lay_lanes(grid, config.lane_spacing_m, config.lane_sample_m)
    assert (distance_to_segments(samples, ROOM.segments()) >= clearance - 1e-6).all()
    lanes = sorted({round(float(y), 2) for y in samples[:, 1]})  # along x: the longer side, fewer pieces
    assert len(lanes) == piece.max() + 1
    assert lanes[0] <= clearance + 0.1 and lanes[-1] >= 3.0 - clearance - 0.1
    assert max(np.diff(lanes)) <= config.lane_spacing_m + 1e-6
    assert samples[:, 0].min() <= clearance + 0.1 and samples[:, 0].max() >= 4.0 - clearance - 0.1


def test_outer_lanes_lie_at_the_exact_lane_clearance_from_the_walls() -> None:
    core = NavigatorCore(ROOM, ROBOT, NavigatorConfig())
    samples, clearance = core.explorer.samples, core.explorer.lane_clearance_m
    d = distance_to_segments(samples, ROOM.segments())
    assert (d >= clearance - 1e-6).all()
    # The first and last lanes (along x) sit at the clearance, not a raster cell short of it: the strip of
    # floor by the wall is then within the body's reach.
    assert abs(samples[:, 1].min() - clearance) < 0.006 and abs(3.0 - samples[:, 1].max() - clearance) < 0.006


def _body_coverage(trajectory: list[tuple[float, float]], margin_m: float) -> float:
    """Share of the floor a body keeping `margin_m` off the walls could pass over (within radius of a centre
    with clearance radius + margin) that it did pass over."""
    xs, ys = np.meshgrid(np.arange(0.05, 4.0, 0.1), np.arange(0.05, 3.0, 0.1))
    cells = np.stack([xs.ravel(), ys.ravel()], axis=1)
    cx, cy = np.meshgrid(np.arange(0.0, 4.0, 0.02), np.arange(0.0, 3.0, 0.02))
    centres = np.stack([cx.ravel(), cy.ravel()], axis=1)
    centres = centres[distance_to_segments(centres, ROOM.segments()) >= ROBOT.radius_m + margin_m]
    floor = cKDTree(centres).query(cells)[0] <= ROBOT.radius_m
    d = cKDTree(np.asarray(trajectory)).query(cells)[0]
    return float((d[floor] <= ROBOT.radius_m).mean())


def test_sweep_covers_an_empty_room_within_a_time_bound_from_its_area() -> None:
    core = NavigatorCore(ROOM, ROBOT, NavigatorConfig(wander="explore"))
    body = KinematicRobot(ROBOT, ROOM, (1.0, 1.0, 0.0))
    spacing = core.config.explore.lane_spacing_m
    lane_s = 12.0 / spacing / ROBOT.cruise_vel_mps  # the lanes' length at cruise speed
    turns_s = (3.0 / spacing) * 2 * (math.pi / 2) / ROBOT.cruise_rot_vel_radps  # two quarter turns a lane
    bound_s = 1.5 * (lane_s + turns_s)
    trajectory: list[tuple[float, float]] = []

    def track(_result) -> bool:  # noqa: ANN001 - StepResult
        trajectory.append((body.x, body.y))
        return False

    run(core, body, bound_s, until=track)
    covered = _body_coverage(trajectory, core.config.explore.lane_margin_m)
    assert covered >= 0.9, (covered, bound_s)
    assert body.stalls == 0


def _wall_sonar(stamp_ns: int) -> tuple[SonarPicture, np.ndarray, np.ndarray]:
    """The robot at (2.0, 0.29) heading +x, 4 cm off the south wall: its front sonars' real readings."""
    body = KinematicRobot(ROBOT, ROOM, (2.0, ROBOT.radius_m + 0.04, 0.0))
    body.t_ns = stamp_ns
    msg = body.sonar_msg()
    pic = SonarPicture(ROBOT, AvoidConfig(), ROOM.segments())
    pic.update(msg, (body.x, body.y, body.theta))
    pts, mapped = pic.points_mapped(stamp_ns)
    return pic, pts, mapped


def test_a_wall_beside_the_lane_does_not_slow_the_robot() -> None:
    stamp = 5_000_000_000
    _, pts, mapped = _wall_sonar(stamp)
    assert mapped.any()
    res = avoid(0.4, 0.0, pts, ROBOT, AvoidConfig(), turn_when_blocked=False, mapped=mapped)
    assert res.v_mps == 0.4 and not res.blocked
    # Without the map the same readings spread over the sonar cones and block the way.
    blind = SonarPicture(ROBOT, AvoidConfig())
    body = KinematicRobot(ROBOT, ROOM, (2.0, ROBOT.radius_m + 0.04, 0.0))
    body.t_ns = stamp
    blind.update(body.sonar_msg())
    assert avoid(0.4, 0.0, blind.points(stamp), ROBOT, AvoidConfig(), turn_when_blocked=False).v_mps < 0.2


def test_a_reading_shorter_than_the_map_predicts_is_not_explained() -> None:
    unit = ROBOT.front_sonars()[3]
    units = [(unit.x_m, unit.y_m, unit.heading_rad)]
    pose = (1.0, 1.5, 0.0)  # facing the east wall 3 m away
    wall = 4.0 - (pose[0] + unit.x_m)
    spot = explain(
        units, [wall / math.cos(unit.heading_rad) + 0.02], pose, ROOM.segments(), ROBOT.sonar_cone_rad, 5.0
    )
    assert spot[0] is not None and abs(pose[0] + spot[0][0] - 4.0) < 0.01
    assert explain(units, [1.0], pose, ROOM.segments(), ROBOT.sonar_cone_rad, 5.0) == [None]


def test_sonar_picture_without_a_pose_keeps_the_cone_points() -> None:
    pic = SonarPicture(ROBOT, AvoidConfig(), ROOM.segments())
    msg = Sonar(stamp_ns=1, robot_id="r1", ranges_m={3: 1.0}, max_range_m=ROBOT.sonar_max_range_m)
    pic.update(msg)
    pts, mapped = pic.points_mapped(1)
    assert len(pts) == 3 and not mapped.any()


def _approach_run(ranges_m: list[float]) -> tuple[NavigatorCore, list[float]]:
    """The robot still at (1.0, 1.5) facing the east wall 3 m away, its two forward sonars reading
    `ranges_m` one SIP (100 ms) after another; the speeds it commands."""
    core = NavigatorCore(ROOM, ROBOT, NavigatorConfig(wander="explore"))
    body = KinematicRobot(ROBOT, ROOM, (1.0, 1.5, 0.0))
    speeds = []
    for k, r in enumerate(ranges_m):
        body.t_ns = 1_000_000_000 + k * 100_000_000
        core.on_pose(body.pose_msg())
        core.on_odom(body.odom_msg())
        msg = body.sonar_msg()
        core.on_sonar(msg.model_copy(update={"ranges_m": msg.ranges_m | {3: r, 4: r}}))
        speeds.append(core.step(body.t_ns).command.v_mps)
    return core, speeds


def test_robot_yields_to_something_walking_at_it() -> None:
    walker = [2.5 - 0.1 * k for k in range(20)]  # 1 m/s toward the robot
    core, speeds = _approach_run(walker)
    ttc, heading = core.sonar.approaching(core._now_ns, 0.0)
    assert ttc < core.config.avoid.yield_time_s and abs(heading) < 0.5
    assert speeds[-1] == 0.0 and max(speeds[-8:]) == 0.0


def test_robot_does_not_yield_to_something_standing_still() -> None:
    core, speeds = _approach_run([1.5] * 20)
    assert core.sonar.approaching(core._now_ns, 0.0)[0] == math.inf
    assert speeds[-1] > 0.0


def test_a_turning_beam_sweeping_onto_something_near_is_not_an_approach() -> None:
    """Turning in place at the cruise rate, a sonar's beam swings from a far surface onto a near one: its
    range falls as fast as a person walking at the robot would make it fall, but nothing moved."""
    ranges = [2.0, 1.6, 1.2, 0.8]

    def ttc(turn_rate_radps: float) -> float:
        pic = SonarPicture(ROBOT, AvoidConfig(), ROOM.segments())
        for k, r in enumerate(ranges):
            stamp = 1_000_000_000 + k * 100_000_000
            msg = Sonar(stamp_ns=stamp, robot_id="r1", ranges_m={3: r}, max_range_m=ROBOT.sonar_max_range_m)
            pic.update(msg, (1.0, 1.5, 0.1 * k * turn_rate_radps))
        return pic.approaching(stamp, 0.0)[0]

    assert ttc(0.0) < AvoidConfig().yield_time_s  # the same ranges facing one way: something approaches
    assert ttc(1.047) == math.inf


def test_crossing_a_lane_does_not_split_it_but_driving_along_or_reaching_its_end_sweeps() -> None:
    """Lanes run along x in ROOM. Crossing one on the way elsewhere leaves it whole (one run, one lane change
    later); driving along it sweeps it; a run's end reached from any side counts."""
    ex = NavigatorCore(ROOM, ROBOT, NavigatorConfig()).explorer
    lane_y = float(np.unique(np.round(ex.samples[:, 1], 3))[2])
    on_lane = np.nonzero(np.abs(ex.samples[:, 1] - lane_y) < 1e-3)[0]
    mid = on_lane[len(on_lane) // 2]
    x = float(ex.samples[mid, 0]) + 0.1  # between two samples
    for y in np.linspace(lane_y - 0.4, lane_y + 0.4, 17):  # straight across, heading north
        ex.observe((x, float(y)), math.pi / 2)
    assert not ex.swept[on_lane].any()
    for y in np.linspace(lane_y - 0.4, lane_y + 0.4, 17):  # the same line without a heading: any counts
        ex.observe((x, float(y)))
    assert ex.swept[mid] and ex.swept[mid + 1] and not ex.swept[on_lane].all()
    ex.swept[:] = False
    for xx in np.linspace(x - 0.5, x + 0.5, 21):  # along it, heading east
        ex.observe((float(xx), lane_y + 0.05), 0.0)
    near = on_lane[np.abs(ex.samples[on_lane, 0] - x) <= 0.5]
    assert ex.swept[near].all() and ex.swept.sum() == len(near)
    end = on_lane[-1]
    ex.observe((float(ex.samples[end, 0]) - 0.02, lane_y), math.pi / 2)  # at the lane's end, facing north
    assert ex.swept[end]


def test_a_lane_found_only_without_the_clutter_must_not_begin_by_driving_into_it() -> None:
    """Boxed in by sonar clutter (a box the map lacks), the wander falls back to lanes planned on the map
    alone; such a path is taken only when its first half metre keeps off the clutter the robot stands by."""
    core = NavigatorCore(ROOM, ROBOT, NavigatorConfig())
    box = np.array([[x, y] for x in np.linspace(1.6, 2.0, 9) for y in np.linspace(1.6, 2.0, 9)])
    grid = core.grid.with_obstacles(box)
    here = (2.25, 1.5)  # south-east of the box, 0.27 m from its corner (2.0, 1.6)
    into = [here, (1.2, 2.4)]  # straight past the corner
    away = [here, (3.2, 1.0)]
    assert not core._leaves_clear(into, grid)
    assert core._leaves_clear(away, grid)
    assert core._leaves_clear(into, core.grid), "on the map alone nothing is in the way"
