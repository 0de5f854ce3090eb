"""deploy/examples/alarm_subscriber.py as a real process on the secure bus: it receives an intruder event and
sends a robot there under its own identity; the navigator receives the target."""

from __future__ import annotations

import json
import subprocess
import sys
import time

from schemas.keys import Keys
from schemas.messages import Event, EventKind, Target
from tests.support import REPO, wait_for

SCRIPT = REPO / "deploy" / "examples" / "alarm_subscriber.py"


def test_example_keys_agree_with_the_key_module() -> None:
    sys.path.insert(0, str(SCRIPT.parent))
    try:
        import alarm_subscriber as example
    finally:
        sys.path.pop(0)
    k = Keys("site-a")
    assert example.EVENT_KEYS.format(prefix="site-a") == k.event("*")
    assert example.TARGET_KEY.format(prefix="site-a", cam="cam7") == k.target("cam7")
    event = Event(
        stamp_ns=5,
        kind=EventKind.INTRUDER_SEEN,
        service="detector",
        instance_id="cam0",
        text="x",
        cam_id="cam0",
        pixel=(3.0, 4.0),
        track_id=2,
    )
    target = Target.model_validate(example.target_for(json.loads(event.encode())))  # valid per the schema
    assert target.source == "alarm" and target.pixel == (3.0, 4.0)


def test_alarm_example_dispatches_a_robot_to_an_intruder(secure_router, session, tmp_path) -> None:
    navigator = session("navigator-r1")
    targets: list[Target] = []
    navigator.subscribe(navigator.keys.target("*"), Target, lambda m, _k: targets.append(m))
    detector = session("detector-cam0")
    out = open(tmp_path / "alarm.out", "w+b")  # noqa: SIM115 - owned by the process
    proc = subprocess.Popen(
        [
            sys.executable,
            str(SCRIPT),
            "--connect",
            secure_router.endpoint,
            "--tls-dir",
            str(secure_router.tls_dir),
            "--identity",
            "alarm-siren1",
            "--dispatch",
            "--count",
            "1",
            "--timeout",
            "30",
        ],
        cwd=REPO,
        stdout=out,
        stderr=subprocess.STDOUT,
    )
    try:
        wait_for(lambda: b"listening on" in (tmp_path / "alarm.out").read_bytes(), 15.0, "the alarm to start")
        event = Event(
            stamp_ns=time.time_ns(),
            kind=EventKind.INTRUDER_SEEN,
            severity="alarm",
            service="detector",
            instance_id="cam0",
            text="person at the door",
            cam_id="cam0",
            pixel=(120.0, 80.0),
            track_id=7,
        )

        def dispatched() -> bool:
            if proc.poll() is None:
                detector.put(detector.keys.event(EventKind.INTRUDER_SEEN.value), event)
            return any(t.source == "alarm" and t.pixel == (120.0, 80.0) for t in targets)

        wait_for(dispatched, 15.0, "the alarm's target at the navigator", interval_s=0.3)
        assert proc.wait(timeout=10) == 0
        assert b'"intruder_seen"' in (tmp_path / "alarm.out").read_bytes()
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(timeout=5)
