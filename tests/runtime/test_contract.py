"""The bus contract: every schema round-trips over a real router, exported schemas are current, and only
schemas/keys.py writes key strings."""

from __future__ import annotations

import json
import re
import subprocess
import sys
import threading
from pathlib import Path

import pytest

from schemas import messages as m
from schemas.export import JSON_DIR, schema_documents
from schemas.keys import Keys
from services.runtime import Bus
from services.runtime.bus import decode
from tests.runtime.examples import example_messages
from tests.support import REPO, wait_for


def natural_key(keys: Keys, msg: m.Message) -> str:
    """The key each example would travel on."""
    match msg:
        case m.CameraFrame():
            return keys.frame(msg.cam_id)
        case m.Detections():
            return keys.detections(msg.cam_id)
        case m.DetectorCommand():
            return keys.detector_command(msg.cam_id)
        case m.Odometry():
            return keys.odom(msg.robot_id)
        case m.Sonar():
            return keys.sonar(msg.robot_id)
        case m.VelocityCommand():
            return keys.cmd_vel(msg.robot_id)
        case m.EStop():
            return keys.estop(msg.robot_id)
        case m.PoseEstimate():
            return keys.pose(msg.robot_id)
        case m.ParticleCloud():
            return keys.particles(msg.robot_id)
        case m.CorrespondenceSample():
            return keys.sample(msg.cam_id)
        case m.LookupRequest() | m.LookupReply():
            return keys.lookup(msg.cam_id)
        case m.Coverage():
            return keys.coverage(msg.cam_id)
        case m.Target():
            return keys.target(msg.cam_id)
        case m.NavigatorState():
            return keys.nav(msg.robot_id)
        case m.Event():
            return keys.event(msg.kind.value)
        case m.Health():
            return keys.health(msg.service, msg.instance_id)
        case m.TruthRobot():
            return keys.truth("robot", msg.robot_id)
        case m.TruthPeople():
            return keys.truth("people")
        case m.TruthMaskRequest() | m.TruthMask():
            return keys.truth_mask(msg.cam_id)
        case m.TruthGroundPixelRequest() | m.TruthGroundPixels():
            return keys.truth_ground_pixel(msg.cam_id)
    raise AssertionError(f"no key for {type(msg).__name__}")


def test_every_schema_round_trips_over_a_real_router(bus: Bus, router) -> None:
    received: list[tuple[str, bytes]] = []
    lock = threading.Lock()

    def on_raw(key: str, payload: bytes) -> None:
        with lock:
            received.append((key, payload))

    bus.subscribe_raw(bus.keys.everything(), on_raw)
    examples = example_messages()

    def arrived(msg: m.Message) -> bool:
        key = natural_key(bus.keys, msg)
        with lock:
            payloads = [p for k, p in received if k == key]
        for payload in payloads:
            try:
                if decode(type(msg), payload) == msg:
                    return True
            except ValueError:
                continue
        return False

    with Bus(bus.config) as sender:

        def all_arrived() -> bool:
            missing = [msg for msg in examples if not arrived(msg)]
            for msg in missing:  # re-send until the route is up; each must arrive intact
                sender.put(natural_key(sender.keys, msg), msg)
            return not missing

        wait_for(all_arrived, 10.0, "every example message to arrive", interval_s=0.2)


def test_another_schema_is_rejected_even_with_overlapping_fields() -> None:
    cmd = m.VelocityCommand(stamp_ns=1, robot_id="r1", v_mps=0.1, omega_radps=0.0)
    with pytest.raises(ValueError, match="intercept.Odometry/1"):
        decode(m.Odometry, cmd.encode())
    with pytest.raises(ValueError):
        decode(m.Target, cmd.encode())


@pytest.mark.parametrize("bad", [b"NaN", b"Infinity", b"-Infinity", b"1e999"])
def test_non_finite_numbers_are_rejected(bad: bytes) -> None:
    payload = m.VelocityCommand(stamp_ns=1, robot_id="r1", v_mps=0.5, omega_radps=0.0).encode()
    with pytest.raises(ValueError):
        decode(m.VelocityCommand, payload.replace(b"0.5", bad))


def test_frames_travel_as_binary_not_json() -> None:
    frame = m.CameraFrame(
        stamp_ns=1, cam_id="c", seq=0, width=2, height=2, pixel_format="gray8", pixels=b"\xff" * 4
    )
    payload = frame.encode()
    assert payload.startswith(b"ICF1") and payload.endswith(b"\xff" * 4)
    with pytest.raises(ValueError, match="pixel bytes"):
        decode(m.CameraFrame, payload[:-1])


def test_exported_json_schemas_are_current() -> None:
    docs = schema_documents()
    on_disk = {p.name: json.loads(p.read_text()) for p in JSON_DIR.glob("*.json")}
    assert set(on_disk) == set(docs), "schemas/json is stale: run `make schemas`"
    for name, doc in docs.items():
        assert on_disk[name] == json.loads(json.dumps(doc)), f"{name} is stale: run `make schemas`"


def test_every_model_has_a_name_and_version() -> None:
    names = [model.schema_name() for model in m.ALL_MESSAGES]
    assert len(set(names)) == len(names)
    assert all(re.fullmatch(r"intercept\.[A-Za-z]+/\d+", n) for n in names)


_STRING = re.compile(r"""(["'])(.*?)(?<!\\)\1""")
_FAMILY = re.compile(r"(?:cam|robot|target|map|event|health|alive|truth)/[\w{]")


def _key_like(line: str) -> bool:
    """Whether a line has a string that looks like a bus key ("{p}/cam/{c}/frame", "robot/all/estop").

    URLs and HTTP paths such as the simulator's "/cam/<id>.mjpg" start with "/" or hold "://"; keys never do."""
    for _quote, content in _STRING.findall(line):
        if "://" in content:
            continue
        for hit in _FAMILY.finditer(content):
            before = content[: hit.start()]
            if before == "" or (len(before) >= 2 and before[-1] == "/" and re.match(r"[\w}\-]", before[-2])):
                return True
    return False


def _python_files(*dirs: str) -> list[Path]:
    return [p for d in dirs for p in (REPO / d).rglob("*.py")]


def test_only_the_keys_module_writes_key_strings() -> None:
    offenders = []
    for path in _python_files("services", "sim", "schemas"):
        if path == REPO / "schemas" / "keys.py":
            continue
        for lineno, line in enumerate(path.read_text().splitlines(), 1):
            if _key_like(line):
                offenders.append(f"{path.relative_to(REPO)}:{lineno}: {line.strip()}")
    assert not offenders, "key strings written outside schemas/keys.py:\n" + "\n".join(offenders)


def test_no_service_reads_simulator_ground_truth() -> None:
    """A service's adapter (and all it imports) never loads the simulator or touches truth keys. The exception:
    the recorder stores and replays every key, truth included, without acting on any. (The evaluations that
    read truth live under `sim/`.)"""
    adapters = sorted((REPO / "services").glob("*/adapter.py"))
    code = (
        "import importlib, sys\n"
        f"mods = {[f'services.{p.parent.name}.adapter' for p in adapters]!r}\n"
        "bad = []\n"
        "for name in mods:\n"
        "    importlib.import_module(name)\n"
        "    if any(m == 'sim' or m.startswith('sim.') for m in sys.modules): bad.append(name)\n"
        "print(bad)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.strip() == "[]", f"adapters that load the simulator: {out.stdout}"
    offenders = []
    for path in _python_files("services"):
        if path.parent.name == "recorder":
            continue
        if re.search(r"\.truth\w*\(", path.read_text()):  # keys.truth(...), keys.truth_mask(...), ...
            offenders.append(str(path.relative_to(REPO)))
    assert not offenders, f"services must not read simulator ground truth: {offenders}"


def test_key_parts_are_validated() -> None:
    keys = Keys()
    assert keys.pose("r1") == "intercept/robot/r1/pose"
    assert Keys("site-a/intercept").frame("cam0") == "site-a/intercept/cam/cam0/frame"
    for bad in ("a/b", "", "x y", "**/x"):
        with pytest.raises(ValueError):
            keys.odom(bad)
