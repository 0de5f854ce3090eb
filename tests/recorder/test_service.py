"""`intercept service recorder` at the rates of a 4-camera, 2-robot deployment: nothing lost, drops reported."""

from __future__ import annotations

import os
import time

from schemas.messages import Health
from services.recorder.playback import read_tape
from services.recorder.traffic import TrafficPublisher, schedule
from tests.recorder.helpers import per_key
from tests.support import wait_for

#: Seconds of 4 x 15 fps 640x480 JPEG + 2 x (odom, sonar, pose at 10 Hz) + events.
DEPLOY_S = float(os.environ.get("INTERCEPT_RECORDER_DEPLOY_S", "4"))


def test_recorder_service_loses_nothing_at_four_camera_two_robot_rates(start_service, bus, tmp_path):
    out = tmp_path / "recordings"
    svc = start_service(
        "recorder", "main", config={"out_dir": str(out), "split_mb": 1.0, "deployment": "lab"}
    )
    healths: list[Health] = []
    bus.subscribe(bus.keys.health("recorder", "main"), Health, lambda h, _k: healths.append(h))
    items = schedule(bus.keys, DEPLOY_S, time.time_ns(), cams=4, robots=2)
    traffic = TrafficPublisher(bus, items)
    traffic.start()
    traffic.join(DEPLOY_S + 20.0)
    wait_for(lambda: healths and healths[-1].received >= len(items), 10.0, "health counting every message")
    last = healths[-1]
    assert last.dropped == 0 and last.drop_reasons == {}, last
    assert "dropped 0" in last.detail and "lab-" in last.detail
    assert svc.stop() == 0
    files = sorted(out.glob("*.mcap"))
    assert len(files) >= 2 and not list(out.glob("*.part"))  # split at 1 MB, every part finished
    sent_keys = {k for k, _ in traffic.sent}
    recorded = [(t.key, t.payload) for t in read_tape(files) if t.key in sent_keys]
    assert per_key(recorded) == per_key(traffic.sent)
    print(
        f"recorder service: {len(items)} messages in {DEPLOY_S} s, {len(files)} files, dropped {last.dropped}"
    )
