"""The navigator as a real service process on a real router: a target becomes a goal through a lookup
answered by a queryable in the test, commands flow, unknown pixels are rejected, e-stop stops."""

from __future__ import annotations

import threading
import time
from pathlib import Path

import zenoh

from schemas.messages import (
    EStop,
    Event,
    EventKind,
    LookupReply,
    LookupRequest,
    NavigatorState,
    NavMode,
    Target,
    VelocityCommand,
)
from schemas.prior_map import save_prior_map
from services.runtime import Bus
from services.runtime.bus import decode, reply
from tests.navigator.kinematic import ROOMS, KinematicRobot
from tests.navigator.test_fsm import ROBOT
from tests.support import Inbox, wait_for


def _table(bus: Bus) -> zenoh.Queryable:
    """Camera cam0's table: pixels with u < 320 map to the right room; the rest are not covered."""

    def answer(query: zenoh.Query) -> None:
        with query:
            req = decode(LookupRequest, query.payload.to_bytes())
            known = req.direction == "pixel_to_ground" and req.point[0] < 320
            reply(
                query,
                LookupReply(
                    stamp_ns=req.stamp_ns,
                    cam_id=req.cam_id,
                    direction=req.direction,
                    query=req.point,
                    known=known,
                    point=(6.5, 2.5) if known else None,
                    uncertainty=0.05 if known else None,
                    reason="" if known else "pixel outside the table's coverage",
                ),
            )

    return bus.queryable_raw(bus.keys.lookup("cam0"), answer)


def test_navigator_service_turns_targets_into_goals_and_commands(
    bus: Bus, start_service, tmp_path: Path
) -> None:
    map_path = tmp_path / "rooms.map.yaml"
    save_prior_map(ROOMS, map_path)
    table = _table(bus)
    events, cmds, states = Inbox(), Inbox(), Inbox()
    bus.subscribe(bus.keys.event("*"), Event, events)
    bus.subscribe(bus.keys.cmd_vel("r1"), VelocityCommand, cmds)
    bus.subscribe(bus.keys.nav("r1"), NavigatorState, states)
    start_service(
        "navigator",
        "r1",
        config={"map_file": str(map_path), "model": "p3dx", "cameras": ["cam0"], "wander": "off"},
    )

    body = KinematicRobot(ROBOT, ROOMS, (1.0, 1.0, 0.0))
    stop = threading.Event()

    def feed() -> None:  # a still robot reporting at 10 Hz, stamped on this machine's clock
        while not stop.is_set():
            body.t_ns = time.time_ns()
            bus.put(bus.keys.pose("r1"), body.pose_msg())
            bus.put(bus.keys.sonar("r1"), body.sonar_msg())
            bus.put(bus.keys.odom("r1"), body.odom_msg())
            time.sleep(0.1)

    feeder = threading.Thread(target=feed, daemon=True)
    feeder.start()
    try:
        wait_for(
            lambda: any(s.mode is NavMode.IDLE and s.localized for s in states.all()), 10.0, "idle state"
        )

        def send(target_id: str, u: float) -> None:
            bus.put(
                bus.keys.target("cam0"),
                Target(
                    stamp_ns=time.time_ns(),
                    target_id=target_id,
                    cam_id="cam0",
                    pixel=(u, 200.0),
                    source="cli",
                ),
            )

        send("t-known", 100.0)
        wait_for(lambda: any(e.kind is EventKind.GOAL_ACCEPTED for e in events.all()), 10.0, "goal accepted")
        accepted = next(e for e in events.all() if e.kind is EventKind.GOAL_ACCEPTED)
        assert accepted.target_id == "t-known" and accepted.ground == (6.5, 2.5) and accepted.robot_id == "r1"
        wait_for(
            lambda: any(s.mode in (NavMode.APPROACH, NavMode.AVOID) and s.path for s in states.all()),
            5.0,
            "approach state with a path",
        )
        wait_for(lambda: any(abs(c.omega_radps) > 0.1 or c.v_mps > 0.05 for c in cmds.all()), 5.0, "motion")

        send("t-unknown", 500.0)
        wait_for(lambda: any(e.kind is EventKind.GOAL_REJECTED for e in events.all()), 10.0, "goal rejected")
        rejected = next(e for e in events.all() if e.kind is EventKind.GOAL_REJECTED)
        assert rejected.target_id == "t-unknown" and "coverage" in rejected.text

        bus.put(bus.keys.estop("*"), EStop(stamp_ns=time.time_ns(), engaged=True, source="test"))
        wait_for(lambda: any(s.mode is NavMode.ESTOP for s in states.all()), 5.0, "estop state")
        n = len(cmds.all())
        time.sleep(0.5)
        later = cmds.all()[n:]
        assert later and all(c.v_mps == 0.0 and c.omega_radps == 0.0 for c in later)
        assert any(e.kind is EventKind.GOAL_ABORTED for e in events.all())
    finally:
        stop.set()
        feeder.join(timeout=2)
        table.undeclare()
