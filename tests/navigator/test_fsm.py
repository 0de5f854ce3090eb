"""The navigator's finite-state machine on the kinematic robot: targets to goals, localization gating,
moving targets, cancel, e-stop and stale inputs."""

from __future__ import annotations

import math

import numpy as np

from schemas.messages import EStop, EventKind, LookupReply, NavMode, Target
from schemas.robot_model import robot_model
from services.navigator.avoid import AvoidConfig
from services.navigator.core import NavigatorConfig, NavigatorCore
from tests.navigator.kinematic import ROOMS, KinematicRobot, run

ROBOT = robot_model("p3dx")


def _setup(wander: str = "off", pose=(1.0, 1.0, 0.0)) -> tuple[NavigatorCore, KinematicRobot]:
    core = NavigatorCore(ROOMS, ROBOT, NavigatorConfig(robot_id="r1", wander=wander))
    body = KinematicRobot(ROBOT, ROOMS, pose)
    run(core, body, 0.3)
    return core, body


def _target(
    body: KinematicRobot,
    target_id: str = "t1",
    track_id: int | None = None,
    cancel: bool = False,
    robot_id: str | None = None,
) -> Target:
    return Target(
        stamp_ns=body.t_ns,
        target_id=target_id,
        cam_id="cam0",
        pixel=(320.0, 240.0),
        source="cli",
        track_id=track_id,
        cancel=cancel,
        robot_id=robot_id,
    )


def _answer(target: Target, point: tuple[float, float] | None, reason: str = "") -> LookupReply:
    return LookupReply(
        stamp_ns=target.stamp_ns,
        cam_id=target.cam_id,
        direction="pixel_to_ground",
        query=target.pixel,
        known=point is not None,
        point=point,
        reason=reason,
        uncertainty=0.05 if point else None,
        method="buckets" if point else "",
    )


def _give_goal(core: NavigatorCore, body: KinematicRobot, point: tuple[float, float], **kw) -> Target:
    target = _target(body, **kw)
    request = core.on_target(target)
    assert request is not None and request.direction == "pixel_to_ground" and request.point == target.pixel
    core.on_lookup_reply(target, _answer(target, point))
    return target


def _kinds(results) -> list[EventKind]:
    return [e.kind for r in results for e in r.events]


def test_goal_is_reached_and_reported_within_tolerance() -> None:
    core, body = _setup()
    _give_goal(core, body, (7.0, 4.0))
    results = run(core, body, 60.0, until=lambda r: EventKind.GOAL_REACHED in [e.kind for e in r.events])
    assert _kinds(results)[:1] == [EventKind.GOAL_ACCEPTED]
    assert EventKind.GOAL_REACHED in _kinds(results)
    assert math.hypot(body.x - 7.0, body.y - 4.0) <= core.config.goal_tolerance_m + 0.05
    assert body.stalls == 0
    assert any(
        r.state.mode is NavMode.APPROACH and r.state.goal is not None and r.state.path for r in results
    )
    assert core.goal is None


def test_unconverged_pose_never_approaches_until_the_localizer_converges() -> None:
    core, body = _setup(wander="explore")
    _give_goal(core, body, (7.0, 4.0))
    unconverged = run(core, body, 8.0, converged=False)
    assert all(r.state.mode is not NavMode.APPROACH for r in unconverged)
    assert all(not r.state.path for r in unconverged), "no plan is followed on an unconverged pose"
    assert core.goal is not None, "the goal waits for the localizer"
    converged = run(core, body, 2.0)
    assert any(r.state.mode in (NavMode.APPROACH, NavMode.AVOID) for r in converged)
    assert converged[-1].state.localized


def test_unknown_lookup_rejects_the_target_with_the_stores_reason() -> None:
    core, body = _setup()
    target = _target(body)
    core.on_target(target)
    core.on_lookup_reply(target, _answer(target, None, reason="pixel outside the table's coverage"))
    res = core.step(body.t_ns)
    assert [e.kind for e in res.events] == [EventKind.GOAL_REJECTED]
    assert "outside the table's coverage" in res.events[0].text
    assert res.state.goal is None and core.goal is None


def test_no_reply_from_the_store_rejects_the_target_saying_so() -> None:
    core, body = _setup()
    target = _target(body)
    core.on_target(target)
    core.on_lookup_reply(target, None, failure="mapping store for cam0 did not answer within 1.0 s")
    events = core.step(body.t_ns).events
    assert [e.kind for e in events] == [EventKind.GOAL_REJECTED]
    assert "did not answer" in events[0].text


def test_goal_with_no_path_is_rejected() -> None:
    core, body = _setup()
    target = _target(body)
    core.on_target(target)
    core.on_lookup_reply(target, _answer(target, (2.0, 2.5)))  # the middle of the box
    events = core.step(body.t_ns).events
    assert [e.kind for e in events] == [EventKind.GOAL_REJECTED]
    assert core.goal is None


def test_same_track_update_moves_the_goal_without_stopping() -> None:
    core, body = _setup()
    _give_goal(core, body, (7.0, 1.0), track_id=5)
    run(core, body, 10.0)
    assert body.v > 0.15
    moved = _target(body, target_id="t1-b", track_id=5)
    core.on_target(moved)
    core.on_lookup_reply(moved, _answer(moved, (7.0, 4.0)))
    after = run(core, body, 3.0)
    assert core.goal is not None and core.goal.y_m == 4.0
    assert min(r.command.v_mps for r in after) > 0.1, "the robot kept moving through the update"
    assert EventKind.GOAL_ABORTED not in _kinds(after) and EventKind.GOAL_ACCEPTED not in _kinds(after)
    rest = run(core, body, 40.0, until=lambda r: EventKind.GOAL_REACHED in [e.kind for e in r.events])
    assert EventKind.GOAL_REACHED in _kinds(rest)
    assert math.hypot(body.x - 7.0, body.y - 4.0) < 0.4


def test_a_different_target_supersedes_the_goal() -> None:
    core, body = _setup()
    _give_goal(core, body, (7.0, 1.0), track_id=5)
    run(core, body, 2.0)
    _give_goal(core, body, (1.0, 4.2), target_id="t2", track_id=6)
    events = core.step(body.t_ns).events
    assert [e.kind for e in events] == [EventKind.GOAL_ABORTED, EventKind.GOAL_ACCEPTED]
    assert core.goal is not None and core.goal.target_id == "t2"


def test_cancel_aborts_the_goal() -> None:
    core, body = _setup(wander="explore")
    _give_goal(core, body, (7.0, 4.0))
    run(core, body, 2.0)
    assert core.on_target(_target(body, cancel=True)) is None
    res = run(core, body, 0.2)
    assert _kinds(res) == [EventKind.GOAL_ABORTED] and "cancel" in res[0].events[0].text
    assert core.goal is None and res[-1].state.mode in (NavMode.WANDER, NavMode.AVOID)


def test_target_for_another_robot_is_ignored() -> None:
    core, body = _setup()
    assert core.on_target(_target(body, robot_id="r2")) is None
    assert core.goal is None


def test_estop_stops_the_robot_and_release_resumes_wander() -> None:
    core, body = _setup(wander="explore")
    _give_goal(core, body, (7.0, 4.0))
    run(core, body, 5.0)
    assert body.v > 0.2
    core.on_estop(EStop(stamp_ns=body.t_ns, robot_id="*", engaged=True, source="console", reason="test"))
    stopped = run(core, body, 2.0)
    assert all(r.command.v_mps == 0.0 and r.command.omega_radps == 0.0 for r in stopped)
    assert all(r.state.mode is NavMode.ESTOP for r in stopped)
    assert EventKind.GOAL_ABORTED in _kinds(stopped) and core.goal is None
    core.on_estop(EStop(stamp_ns=body.t_ns, robot_id="r1", engaged=False, source="console"))
    resumed = run(core, body, 3.0)
    assert resumed[-1].state.mode in (NavMode.WANDER, NavMode.AVOID)
    assert max(r.command.v_mps for r in resumed) > 0.1


def test_stale_sonar_stops_the_robot() -> None:
    core, body = _setup(wander="explore")
    run(core, body, 3.0)
    assert body.v > 0.1
    res = None
    for _ in range(20):  # poses keep coming, sonar has stopped
        body.advance(0.1)
        core.on_pose(body.pose_msg())
        res = core.step(body.t_ns)
    assert res is not None and res.command.v_mps == 0.0 and res.state.mode is NavMode.IDLE


def test_odd_inputs_do_not_crash_the_core() -> None:
    from schemas.messages import PoseEstimate, Sonar

    core, body = _setup(wander="explore")
    far = PoseEstimate(
        stamp_ns=body.t_ns + 1,
        robot_id="r1",
        map_id="x",
        x_m=500.0,
        y_m=-300.0,
        theta_rad=9.0,
        covariance=(0.0,) * 9,
        converged=True,
        confidence=1.0,
        n_particles=1,
    )
    core.on_pose(far)
    core.on_sonar(
        Sonar(stamp_ns=body.t_ns + 1, robot_id="r1", ranges_m={3: 0.0, 20: 1.0, 31: 9.0}, max_range_m=4.335)
    )
    res = core.step(body.t_ns + 2)
    assert res.state.robot_id == "r1"
    target = _target(body)
    core.on_target(target)
    core.on_lookup_reply(target, _answer(target, (1e6, -1e6)))  # far off the map
    assert [e.kind for e in core.step(body.t_ns + 3).events] == [EventKind.GOAL_REJECTED]
    core.on_lookup_reply(_target(body, target_id="never-asked"), _answer(target, (7.0, 4.0)))
    assert core.goal is None, "a reply nobody asked for is ignored"


def test_a_goal_round_a_wall_end_is_reached_without_the_body_touching_the_wall() -> None:
    """Set off beside a partition's end, facing it, for a goal behind it: the map guard holds the body off
    the end the sonar cones miss, and the approach steers back onto its path (which keeps the inflation
    from the walls) instead of waiting there."""
    from schemas.prior_map import PriorMap
    from services.navigator.grid import face_distance_m

    room = PriorMap(
        name="room",
        outline=((0.0, 0.0), (4.0, 0.0), (4.0, 3.0), (0.0, 3.0)),
        walls=(((2.0, 0.0), (2.0, 1.5)),),
    )
    start = (2.12, 1.82, math.atan2(1.5 - 1.82, 2.0 - 2.12))
    closest = {}
    for guard_m in (AvoidConfig().map_guard_m, -1.0):
        config = NavigatorConfig(robot_id="r1", wander="off", avoid=AvoidConfig(map_guard_m=guard_m))
        core = NavigatorCore(room, ROBOT, config)
        body = KinematicRobot(ROBOT, room, start)
        run(core, body, 0.3)
        _give_goal(core, body, (1.0, 0.6))
        track: list[tuple[float, float]] = []

        def done(res, track=track, body=body) -> bool:
            track.append((body.x, body.y))
            return any(e.kind is EventKind.GOAL_REACHED for e in res.events)

        results = run(core, body, 60.0, until=done)
        assert EventKind.GOAL_REACHED in _kinds(results)
        closest[guard_m] = float(face_distance_m(np.asarray(track), room, 0.06).min())
    # The partition counted 6 cm thick each side (it is built thicker than its line): the guarded body keeps
    # the guard's centimetre from it all the way; unguarded, the same start comes closer.
    keep = ROBOT.radius_m + AvoidConfig().map_guard_m
    assert closest[AvoidConfig().map_guard_m] >= keep
    assert closest[-1.0] < keep
