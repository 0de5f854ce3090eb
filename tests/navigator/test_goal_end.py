"""A goal close to the robot, or beside clutter the sonar saw, is driven to itself: the planner ends its
paths at the free cell centre nearest the goal, which can be the robot's own cell or a cell beyond the
tolerance."""

from __future__ import annotations

import math

import numpy as np

from schemas.messages import EventKind, LookupReply, Target
from schemas.robot_model import robot_model
from services.navigator.core import NavigatorConfig, NavigatorCore
from tests.navigator.kinematic import ROOMS, KinematicRobot, run

ROBOT = robot_model("p3dx")


def _give_goal(core: NavigatorCore, body: KinematicRobot, point: tuple[float, float]) -> None:
    target = Target(stamp_ns=body.t_ns, target_id="t1", cam_id="cam0", pixel=(1.0, 2.0), source="cli")
    assert core.on_target(target) is not None
    core.on_lookup_reply(
        target,
        LookupReply(
            stamp_ns=body.t_ns,
            cam_id="cam0",
            direction="pixel_to_ground",
            query=target.pixel,
            known=True,
            point=point,
            uncertainty=0.02,
            method="fitted",
        ),
    )


def _reached(results) -> bool:
    return any(e.kind is EventKind.GOAL_REACHED for r in results for e in r.events)


def test_goal_in_the_robots_own_planning_cell_beyond_the_tolerance_is_reached() -> None:
    core = NavigatorCore(ROOMS, ROBOT, NavigatorConfig(robot_id="r1", wander="off"))
    cx, cy = (float(v) for v in core.grid.to_xy(core.grid.to_cell(np.array([[3.0, 4.0]])))[0])
    start, goal = (cx - 0.045, cy - 0.045), (cx + 0.045, cy + 0.045)  # one cell, 0.127 m apart
    assert math.dist(start, goal) > core.config.goal_tolerance_m
    body = KinematicRobot(ROBOT, ROOMS, (*start, math.pi / 4))
    run(core, body, 0.3)
    _give_goal(core, body, goal)
    results = run(core, body, 15.0, until=lambda r: _reached([r]))
    assert _reached(results)
    assert math.hypot(body.x - goal[0], body.y - goal[1]) <= core.config.goal_tolerance_m + 0.02


def test_path_ends_at_the_goal_when_clutter_pushes_the_plan_off_it() -> None:
    core = NavigatorCore(ROOMS, ROBOT, NavigatorConfig(robot_id="r1", wander="off"))
    body = KinematicRobot(ROBOT, ROOMS, (5.0, 1.0, 0.0))
    run(core, body, 0.3)
    goal = (7.0, 1.0)
    # Sonar hits remembered 0.3 m beyond the goal: on the grid with clutter the goal's cell is not free.
    core._clutter.append((body.t_ns, np.array([[7.3, 1.0], [7.3, 0.9], [7.3, 1.1]])))
    assert not core._grid_with_clutter(static=False).is_traversable(np.array([goal]))[0]
    _give_goal(core, body, goal)
    run(core, body, 0.2)
    path = core._goal.path
    assert path is not None and math.dist(path[-1], goal) < 1e-6
    results = run(core, body, 20.0, until=lambda r: _reached([r]))
    assert _reached(results)
