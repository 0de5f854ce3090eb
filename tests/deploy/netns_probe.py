"""A bus observer for the multi-host tests, run inside a network namespace: prints one line per message, as
the identity given (the recorder may read everything):

    frame <stamp_ns> <cam>                 det <stamp_ns> <cam> <robots sighted> <best confidence> <blobs> <robot u> <robot v>
    odom <stamp_ns> <robot> <v_mps>        pose <stamp_ns> <robot> <converged>
    sample <stamp_ns> <cam> <sample_id> <u> <v>     nav <stamp_ns> <robot> <mode>
    event <stamp_ns> <kind> <target_id> <text>

(a frame's stamp is 0: it is not decoded).
"""

from __future__ import annotations

import argparse
import sys
import threading
from pathlib import Path

from schemas.messages import (
    CorrespondenceSample,
    Detections,
    Event,
    NavigatorState,
    Odometry,
    PoseEstimate,
)
from services.runtime import Bus, BusConfig


def main(argv: list[str] | None = None) -> int:
    """Print a line per message of the chosen kinds until stdin closes."""
    p = argparse.ArgumentParser()
    p.add_argument("--connect", required=True)
    p.add_argument("--tls-dir", type=Path, required=True)
    p.add_argument("--identity", default="recorder-main")
    p.add_argument(
        "--kinds", default="frame,odom", help="comma-separated: frame,det,odom,pose,nav,sample,event"
    )
    args = p.parse_args(argv)
    kinds = set(args.kinds.split(","))
    bus = Bus(BusConfig(zenoh_connect=[args.connect], tls_dir=args.tls_dir, identity=args.identity))
    lock = threading.Lock()

    def say(*words: object) -> None:
        with lock:
            print(*words, flush=True)

    k = bus.keys
    if "frame" in kinds:  # raw: no need to decode pixels
        bus.subscribe_raw(k.frame("*"), lambda key, _p: say("frame", 0, k.parse(key)[1]))
    if "det" in kinds:
        bus.subscribe(
            k.detections("*"),
            Detections,
            lambda m, _k: say(
                "det",
                m.stamp_ns,
                m.cam_id,
                len(m.robots),
                f"{max((r.confidence for r in m.robots), default=0):.2f}",
                len(m.blobs),
                *(f"{v:.0f}" for v in (m.robot.contact if m.robot else (-1, -1))),
            ),
        )
    if "odom" in kinds:
        bus.subscribe(
            k.odom("*"), Odometry, lambda m, _k: say("odom", m.stamp_ns, m.robot_id, f"{m.v_mps:.2f}")
        )
    if "pose" in kinds:
        bus.subscribe(
            k.pose("*"), PoseEstimate, lambda m, _k: say("pose", m.stamp_ns, m.robot_id, int(m.converged))
        )
    if "nav" in kinds:
        bus.subscribe(
            k.nav("*"), NavigatorState, lambda m, _k: say("nav", m.stamp_ns, m.robot_id, m.mode.value)
        )
    if "sample" in kinds:

        def on_sample(m: CorrespondenceSample, _key: str) -> None:
            say("sample", m.stamp_ns, m.cam_id, m.sample_id, repr(m.pixel[0]), repr(m.pixel[1]))

        bus.subscribe(k.sample("*"), CorrespondenceSample, on_sample)
    if "event" in kinds:

        def on_event(m: Event, _key: str) -> None:
            say("event", m.stamp_ns, m.kind.value, m.target_id or "-", m.text.replace("\n", " "))

        bus.subscribe(k.event("*"), Event, on_event)
    say("ready")
    sys.stdin.read()  # the test closes stdin (or kills us) to stop
    bus.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
