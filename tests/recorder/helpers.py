"""Helpers for the recorder tests: keys for example messages, reading files back."""

from __future__ import annotations

from pathlib import Path

from mcap.reader import make_reader

from schemas import messages as m
from schemas.keys import Keys
from services.recorder.recording import ROLE

KEYS = Keys()


def key_for(message: m.Message) -> str:
    """A plausible bus key for any example message."""
    k = KEYS
    by_model = {
        m.CameraFrame: lambda: k.frame(message.cam_id),
        m.Detections: lambda: k.detections(message.cam_id),
        m.DetectorCommand: lambda: k.detector_command(message.cam_id),
        m.Odometry: lambda: k.odom(message.robot_id),
        m.Sonar: lambda: k.sonar(message.robot_id),
        m.VelocityCommand: lambda: k.cmd_vel(message.robot_id),
        m.EStop: lambda: k.estop(message.robot_id),
        m.PoseEstimate: lambda: k.pose(message.robot_id),
        m.ParticleCloud: lambda: k.particles(message.robot_id),
        m.CorrespondenceSample: lambda: k.sample(message.cam_id),
        m.Coverage: lambda: k.coverage(message.cam_id),
        m.Target: lambda: k.target(message.cam_id),
        m.NavigatorState: lambda: k.nav(message.robot_id),
        m.Event: lambda: k.event(message.kind.value),
        m.Health: lambda: k.health(message.service, message.instance_id),
        m.TruthRobot: lambda: k.truth("robot", message.robot_id),
        m.TruthPeople: lambda: k.truth("people"),
    }
    make = by_model.get(type(message))
    return make() if make else k.bench(type(message).__name__)


def bus_messages(path: Path) -> list[tuple[str, bytes, int, int]]:
    """(key, payload, log_time, publish_time) of a file's bus channels, in file order."""
    with open(path, "rb") as f:
        reader = make_reader(f, validate_crcs=True)
        return [
            (ch.topic, msg.data, msg.log_time, msg.publish_time)
            for _s, ch, msg in reader.iter_messages(log_time_order=False)
            if ch.metadata.get(ROLE) == "bus"
        ]


def per_key(pairs: list[tuple[str, bytes]]) -> dict[str, list[bytes]]:
    """Payloads grouped by key, in order."""
    out: dict[str, list[bytes]] = {}
    for key, payload in pairs:
        out.setdefault(key, []).append(payload)
    return out
