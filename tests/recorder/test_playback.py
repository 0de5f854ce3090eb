"""The replay core: reading recordings back in order, selecting, remapping and scheduling."""

from __future__ import annotations

import json

import pytest

from schemas import messages as m
from services.recorder.playback import (
    KeyFilter,
    Remap,
    due_offset_ns,
    parse_remap,
    read_tape,
    recording_span_ns,
)
from services.recorder.recording import Recording, RecordingOptions
from tests.recorder.helpers import KEYS, key_for
from tests.runtime.examples import example_messages


def _odom(robot: str, stamp_ns: int) -> m.Odometry:
    return m.Odometry(stamp_ns=stamp_ns, robot_id=robot, x_m=0, y_m=0, theta_rad=0, v_mps=0, omega_radps=0)


def test_parts_of_a_recording_read_back_as_one_tape_in_order(tmp_path):
    rec = Recording(RecordingOptions(out_dir=tmp_path, split_ns=int(1e9)), KEYS)
    sent = []
    for i in range(30):
        key, msg = (KEYS.odom("r1"), _odom("r1", i)) if i % 2 else (KEYS.odom("r2"), _odom("r2", i))
        rec.write(key, msg.encode(), int(i * 0.2e9))
        sent.append((key, msg.encode(), int(i * 0.2e9)))
    files = rec.close()
    assert len(files) == 6
    got = [
        (t.key, t.payload, t.log_ns) for t in read_tape(list(reversed(files)))
    ]  # order of arguments does not matter
    assert got == sent
    assert recording_span_ns(files) == (0, int(29 * 0.2e9))


def test_start_and_end_bound_the_tape_by_log_time(tmp_path):
    rec = Recording(RecordingOptions(out_dir=tmp_path), KEYS)
    for i in range(10):
        rec.write(KEYS.odom("r1"), _odom("r1", i).encode(), i * 1_000)
    files = rec.close()
    assert [t.log_ns for t in read_tape(files, start_ns=3_000, end_ns=6_000)] == [3_000, 4_000, 5_000]


def test_key_filter_follows_zenoh_key_expressions():
    keep = KeyFilter([KEYS.frame("*"), "intercept/robot/r1/**"])
    assert keep(KEYS.frame("cam3")) and keep(KEYS.odom("r1")) and keep(KEYS.pose("r1"))
    assert not keep(KEYS.odom("r2")) and not keep(KEYS.detections("cam3"))
    assert KeyFilter(None)(KEYS.odom("r2"))


def test_remap_renames_ids_in_keys_and_payloads_and_leaves_other_messages_byte_identical():
    remap = Remap(KEYS, parse_remap(["cam0=cam9", "r1=r7"]))
    for msg in example_messages():
        key = key_for(msg)
        out_key, out = remap.key(key), remap.payload(key, msg.encode())
        again = type(msg).decode(out)
        ids = {getattr(msg, f, None) for f in ("cam_id", "robot_id")}
        if ids & {"cam0", "r1"}:
            assert out != msg.encode()
            assert {getattr(again, f, None) for f in ("cam_id", "robot_id")} & {"cam0", "r1"} == set()
        else:
            assert out == msg.encode()
        assert "cam0" not in out_key.split("/") and "r1" not in out_key.split("/")
    frame = example_messages()[0]
    assert remap.key(KEYS.frame("cam0")) == KEYS.frame("cam9")
    moved = m.CameraFrame.decode(remap.payload(KEYS.frame("cam0"), frame.encode()))
    assert moved.cam_id == "cam9" and moved.pixels == frame.pixels
    assert remap.key(KEYS.health("detector", "cam0")) == KEYS.health("detector", "cam9")


def test_remap_renames_nested_ids():
    det = next(x for x in example_messages() if isinstance(x, m.Detections))
    out = json.loads(Remap(KEYS, {"r1": "r7"}).payload(KEYS.detections("cam0"), det.encode()))
    assert out["robot"]["robot_id"] == "r7" and out["cam_id"] == "cam0"


def test_remap_keys_only_keeps_payload_bytes():
    odom = _odom("r1", 5).encode()
    remap = Remap(KEYS, {"r1": "r7"}, keys_only=True)
    assert remap.key(KEYS.odom("r1")) == KEYS.odom("r7") and remap.payload(KEYS.odom("r1"), odom) == odom


@pytest.mark.parametrize("bad", ["cam0", "=cam9", "cam0=", "cam0=a/b"])
def test_bad_remaps_are_refused_with_a_reason(bad):
    with pytest.raises(ValueError, match="remap"):
        Remap(KEYS, parse_remap([bad]))


def test_due_offsets_scale_with_rate():
    assert due_offset_ns(3_000_000_000, 1_000_000_000, 1.0) == 2_000_000_000
    assert due_offset_ns(3_000_000_000, 1_000_000_000, 2.0) == 1_000_000_000
