"""Held targets: a pixel the camera's table cannot answer yet is kept, asked again, and goes to the floor
where that camera saw the robot, instead of being rejected at once."""

from __future__ import annotations

import numpy as np

from schemas.messages import EventKind, LookupReply, LookupRequest, Target
from schemas.robot_model import robot_model
from services.navigator.core import NavigatorConfig, NavigatorCore
from tests.navigator.kinematic import ROOMS, KinematicRobot
from tests.navigator.test_provisional_goals import _drive, _events

ROBOT = robot_model("p3dx")
GOAL = (6.5, 4.0)
SEEN = ((6.0, 3.8), (6.2, 3.9))  # where the camera saw the robot nearest the target's pixel


def _not_yet(request: LookupRequest, learnable: bool = True) -> LookupReply:
    return LookupReply(
        stamp_ns=request.stamp_ns, cam_id=request.cam_id, direction="pixel_to_ground", query=request.point,
        known=False, method="buckets", reason="table not learned yet (40 samples)" if learnable else "pixel outside the image",
        learnable=learnable, seen_near=SEEN if learnable else (),
    )  # fmt: skip


def _firm(request: LookupRequest) -> LookupReply:
    return LookupReply(
        stamp_ns=request.stamp_ns, cam_id=request.cam_id, direction="pixel_to_ground", query=request.point,
        known=True, point=GOAL, uncertainty=0.05, method="fitted",
    )  # fmt: skip


def _setup(**config) -> tuple[NavigatorCore, KinematicRobot]:
    core = NavigatorCore(ROOMS, ROBOT, NavigatorConfig(robot_id="r1", wander="off", **config))
    return core, KinematicRobot(ROBOT, ROOMS, (1.0, 1.0, 0.0))


def test_a_target_the_table_learns_later_is_held_then_reached() -> None:
    core, body = _setup()
    asked: list[int] = []

    def table(request: LookupRequest, body: KinematicRobot) -> LookupReply:
        asked.append(body.t_ns)
        return _not_yet(request) if len(asked) <= 4 else _firm(request)

    events = _events(_drive(core, body, table, 90.0))
    kinds = [e.kind for e in events]
    assert kinds[0] is EventKind.GOAL_HELD and "not learned yet" in events[0].text
    assert EventKind.GOAL_REJECTED not in kinds
    assert kinds[-2:] == [EventKind.GOAL_ACCEPTED, EventKind.GOAL_REACHED]
    assert kinds.count(EventKind.GOAL_HELD) == 1
    gaps_s = np.diff(asked[:5]) / 1e9
    assert np.all((gaps_s > 1.5) & (gaps_s < 2.5))  # asked again every refine period while held
    assert core.held is None and len(core.memory.focus) == 0


def test_a_held_target_is_rejected_when_its_time_is_up() -> None:
    core, body = _setup(hold_s=6.0)
    results = _drive(core, body, lambda request, _b: _not_yet(request), 20.0)
    events = _events(results)
    assert [e.kind for e in events] == [EventKind.GOAL_HELD, EventKind.GOAL_REJECTED]
    assert "still so after 6 s" in events[1].text
    held_s = (results.index(next(r for r in results if r.events and r.events[0] is events[1]))) * 0.1
    assert 5.5 <= held_s <= 8.5


def test_a_bad_query_or_holding_off_rejects_at_once() -> None:
    for learnable, hold_s in ((False, 90.0), (True, 0.0)):
        core, body = _setup(hold_s=hold_s)
        events = _events(_drive(core, body, lambda request, _b, k=learnable: _not_yet(request, k), 5.0))
        assert [e.kind for e in events] == [EventKind.GOAL_REJECTED]


def test_cancelling_a_held_target_drops_it() -> None:
    core, body = _setup()
    target = Target(stamp_ns=body.t_ns, target_id="t1", cam_id="cam0", pixel=(400.0, 300.0), source="cli")
    core.on_lookup_reply(target, _not_yet(core.on_target(target)))
    assert core.held is not None and len(core.memory.focus) == 2
    core.on_target(target.model_copy(update={"cancel": True}))
    events = core.step(body.t_ns).events
    assert [e.kind for e in events] == [EventKind.GOAL_HELD, EventKind.GOAL_ABORTED]
    assert core.held is None and len(core.memory.focus) == 0


def test_while_held_the_sweep_goes_first_where_the_camera_saw_the_robot() -> None:
    pose = (1.0, 1.0, 0.0)
    core = NavigatorCore(ROOMS, ROBOT, NavigatorConfig(robot_id="r1"))
    plain = core.explorer.choose(pose, 0)
    core.memory.focus = np.array(SEEN)
    focused = core.explorer.choose(pose, 0)
    assert plain is not None and focused is not None

    def nearest_m(path) -> float:
        pts = np.asarray(path[1:])
        return float(np.min(np.hypot(pts[:, 0] - SEEN[0][0], pts[:, 1] - SEEN[0][1])))

    assert nearest_m(plain[1]) > 2.0  # the room the robot is in comes first ...
    assert nearest_m(focused[1]) < 1.0  # ... unless a held target's camera saw the robot in the other
