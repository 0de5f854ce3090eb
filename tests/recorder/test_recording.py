"""The recording core: what goes into the MCAP file, without a bus."""

from __future__ import annotations

import base64
import json
from pathlib import Path

import cv2
import numpy as np
import pytest
from mcap.reader import make_reader

from schemas import messages as m
from schemas.export import schema_documents
from services.recorder import foxglove
from services.recorder.recording import Attachment, Recording, RecordingOptions
from services.recorder.traffic import jpeg_frames
from tests.recorder.helpers import KEYS, bus_messages, key_for
from tests.runtime.examples import STAMP, example_messages


def _record(tmp_path: Path, items, **options) -> tuple[Recording, list[Path]]:
    rec = Recording(RecordingOptions(out_dir=tmp_path, **options), KEYS)
    for key, payload, receive_ns in items:
        rec.write(key, payload, receive_ns)
    return rec, rec.close()


def test_every_model_is_recorded_byte_identical_with_its_stamp_as_publish_time(tmp_path):
    messages = example_messages()
    items = [(key_for(msg), msg.encode(), 1_000 + i) for i, msg in enumerate(messages)]
    rec, files = _record(tmp_path, items)
    assert len(files) == 1 and rec.stats.dropped == {}
    got = bus_messages(files[0])
    assert [(k, p) for k, p, _, _ in got] == [(k, p) for k, p, _ in items]
    assert [log for _, _, log, _ in got] == [r for _, _, r in items]
    assert {pub for _, _, _, pub in got} == {STAMP}


def test_channels_carry_the_json_schema_of_their_model(tmp_path):
    messages = example_messages()
    _, files = _record(tmp_path, [(key_for(msg), msg.encode(), 1) for msg in messages])
    docs = {doc["x-intercept-type"]: doc for doc in schema_documents().values()}
    with open(files[0], "rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None and summary.chunk_indexes and summary.statistics is not None
    bus_channels = [c for c in summary.channels.values() if c.metadata["intercept.role"] == "bus"]
    assert len(bus_channels) == len(messages)
    for ch in bus_channels:
        schema = summary.schemas[ch.schema_id]
        assert json.loads(schema.data) == docs[schema.name]
        if schema.name == m.CameraFrame.schema_name():
            assert ch.message_encoding == "x-intercept-frame"
        else:
            assert (ch.message_encoding, schema.encoding) == ("json", "jsonschema")


def test_jpeg_frames_get_a_compressed_image_view_with_the_same_jpeg(tmp_path):
    jpeg = jpeg_frames(1)[0]
    frame = m.CameraFrame(
        stamp_ns=5_000_000_123, cam_id="cam2", seq=1, width=640, height=480, pixel_format="jpeg", pixels=jpeg
    )
    _, files = _record(tmp_path, [(KEYS.frame("cam2"), frame.encode(), 10)])
    with open(files[0], "rb") as f:
        views = [
            (s, c, msg) for s, c, msg in make_reader(f).iter_messages(topics=[KEYS.frame("cam2") + "#image"])
        ]
    assert len(views) == 1
    schema, channel, msg = views[0]
    assert schema.name == "foxglove.CompressedImage" and schema.encoding == "jsonschema"
    assert channel.message_encoding == "json" and channel.metadata["intercept.role"] == "view"
    body = json.loads(msg.data)
    assert body["timestamp"] == {"sec": 5, "nsec": 123} and body["frame_id"] == "cam2"
    assert body["format"] == "jpeg" and base64.b64decode(body["data"]) == jpeg


def test_raw_frames_are_encoded_to_jpeg_for_the_view():
    rng = np.random.default_rng(1)
    image = cv2.GaussianBlur(rng.integers(0, 255, (48, 64, 3), dtype=np.uint8), (5, 5), 0)
    frame = m.CameraFrame(
        stamp_ns=1, cam_id="cam0", seq=0, width=64, height=48, pixel_format="bgr8", pixels=image.tobytes()
    )
    decoded = cv2.imdecode(np.frombuffer(foxglove.jpeg_bytes(frame), np.uint8), cv2.IMREAD_COLOR)
    assert decoded.shape == (48, 64, 3)
    assert np.abs(decoded.astype(int) - image.astype(int)).mean() < 8
    gray = m.CameraFrame(
        stamp_ns=1,
        cam_id="cam0",
        seq=0,
        width=64,
        height=48,
        pixel_format="gray8",
        pixels=image[:, :, 0].tobytes(),
    )
    assert cv2.imdecode(np.frombuffer(foxglove.jpeg_bytes(gray), np.uint8), cv2.IMREAD_UNCHANGED).shape == (
        48,
        64,
    )


def test_poses_get_a_pose_in_frame_view_with_yaw_as_quaternion(tmp_path):
    pose = m.PoseEstimate(
        stamp_ns=7,
        robot_id="r1",
        map_id="paper",
        x_m=1.5,
        y_m=-2.0,
        theta_rad=np.pi / 2,
        covariance=(0.0,) * 9,
        converged=True,
        confidence=1.0,
        n_particles=10,
    )
    _, files = _record(tmp_path, [(KEYS.pose("r1"), pose.encode(), 10)])
    with open(files[0], "rb") as f:
        [(schema, _c, msg)] = list(make_reader(f).iter_messages(topics=[KEYS.pose("r1") + "#pose"]))
    body = json.loads(msg.data)
    assert schema.name == "foxglove.PoseInFrame" and body["frame_id"] == "paper"
    assert body["pose"]["position"] == {"x": 1.5, "y": -2.0, "z": 0.0}
    q = body["pose"]["orientation"]
    assert q["z"] == pytest.approx(np.sqrt(0.5)) and q["w"] == pytest.approx(np.sqrt(0.5))


def test_invalid_payloads_are_dropped_and_counted_by_reason(tmp_path):
    odom = example_messages()[3]
    items = [
        (KEYS.odom("r1"), b"\xff\x00 not json", 1),
        (KEYS.bench("x"), b'{"type": "intercept.Nope/1", "stamp_ns": 1}', 2),
        (KEYS.odom("r1"), b'{"type": "intercept.Odometry/1", "stamp_ns": -1}', 3),
        (KEYS.frame("cam0"), b"ICF1\xff\xff\xff\xff", 4),
        (KEYS.odom("r1"), odom.encode(), 5),
    ]
    rec, files = _record(tmp_path, items)
    assert rec.stats.messages == 1 and sum(rec.stats.dropped.values()) == 4
    assert set(rec.stats.dropped) == {
        "payload is neither a camera frame nor a JSON object",
        "unknown message type 'intercept.Nope/1'",
        "invalid intercept.Odometry/1",
        "invalid intercept.CameraFrame/1",
    }
    assert [p for _, p, _, _ in bus_messages(files[0])] == [odom.encode()]


def test_log_time_never_goes_backwards_when_the_clock_does(tmp_path):
    msg = example_messages()[3]
    _, files = _record(tmp_path, [(KEYS.odom("r1"), msg.encode(), t) for t in (100, 300, 200, 400)])
    assert [log for _, _, log, _ in bus_messages(files[0])] == [100, 300, 300, 400]


def test_split_by_duration_starts_new_parts_each_with_metadata_and_attachments(tmp_path):
    robot_file = tmp_path / "p3dx.yaml"
    robot_file.write_text("name: p3dx\n")
    msg = example_messages()[3]
    items = [(KEYS.odom("r1"), msg.encode(), int(i * 0.25e9)) for i in range(20)]  # 5 s
    rec, files = _record(
        tmp_path / "out",
        items,
        split_ns=int(2e9),
        deployment="lab",
        metadata={"zenoh_version": "1.10.2"},
        attachments=(Attachment.from_file(robot_file),),
    )
    assert len(files) == 3 and all(f.name.startswith("lab-") for f in files)
    assert not list((tmp_path / "out").glob("*.part"))
    counts = []
    for i, path in enumerate(files):
        with open(path, "rb") as f:
            reader = make_reader(f)
            [meta] = list(reader.iter_metadata())
            [att] = list(reader.iter_attachments())
            counts.append(reader.get_summary().statistics.message_count)
        assert meta.metadata == {"zenoh_version": "1.10.2", "deployment": "lab", "part": str(i)}
        assert (att.name, att.media_type, att.data) == ("p3dx.yaml", "application/yaml", b"name: p3dx\n")
    assert counts == [8 * 2, 8 * 2, 4 * 2]  # bus + pose view per message
    assert sum(len(bus_messages(f)) for f in files) == 20


def test_split_by_size_keeps_parts_near_the_limit(tmp_path):
    rng = np.random.default_rng(3)
    items = []
    for i in range(120):  # 2.4 MB of incompressible "JPEG" data
        pixels = rng.integers(0, 255, 20_000, dtype=np.uint8).tobytes()
        f = m.CameraFrame(
            stamp_ns=i, cam_id="cam0", seq=i, width=640, height=480, pixel_format="jpeg", pixels=pixels
        )
        items.append((KEYS.frame("cam0"), f.encode(), i))
    rec, files = _record(tmp_path, items, split_bytes=1_000_000, chunk_bytes=256_000, views=False)
    sizes = [p.stat().st_size for p in files]
    assert len(files) >= 2 and all(s < 1_000_000 + 400_000 for s in sizes[:-1])
    assert sum(len(bus_messages(f)) for f in files) == 120
