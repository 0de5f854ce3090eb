"""`intercept record`, `intercept replay` and `intercept bench recorder` options, as real processes."""

from __future__ import annotations

import json
import subprocess
import threading
import time

from schemas import messages as m
from services.recorder.recording import Recording, RecordingOptions
from services.runtime import Bus
from tests.recorder.helpers import KEYS
from tests.support import REPO, child_env, intercept_argv, wait_for

T0 = 1_700_000_000_000_000_000


def _odom(robot: str, stamp_ns: int) -> m.Odometry:
    return m.Odometry(stamp_ns=stamp_ns, robot_id=robot, x_m=0, y_m=0, theta_rad=0, v_mps=0, omega_radps=0)


def _frame(cam: str, seq: int) -> m.CameraFrame:
    return m.CameraFrame(
        stamp_ns=T0 + seq, cam_id=cam, seq=seq, width=2, height=1, pixel_format="gray8", pixels=b"\x00\xff"
    )


def test_replay_filters_remaps_windows_and_speeds_up(router, bus: Bus, tmp_path):
    rec = Recording(RecordingOptions(out_dir=tmp_path), KEYS)
    for i in range(30):  # 3 s at 10 Hz
        rec.write(KEYS.frame("cam0"), _frame("cam0", i).encode(), T0 + i * 100_000_000)
        rec.write(KEYS.odom("r1"), _odom("r1", T0 + i).encode(), T0 + i * 100_000_000)
    [path] = rec.close()
    got: list[tuple[str, bytes, float]] = []
    lock = threading.Lock()

    def on_sample(key: str, payload: bytes) -> None:
        with lock:
            got.append((key, payload, time.monotonic()))

    bus.subscribe_raw(KEYS.everything(), on_sample)
    time.sleep(0.3)
    argv = intercept_argv(
        "replay",
        str(path),
        "--keys",
        KEYS.frame("*"),
        "--remap",
        "cam0=cam9",
        "--start",
        "1",
        "--end",
        "2",
        "--rate",
        "4",
        "--json",
    )
    done = subprocess.run(argv, cwd=REPO, env=router.env, capture_output=True, timeout=60)
    assert done.returncode == 0, done.stderr.decode()[-2000:]
    assert "replay [" in done.stderr.decode()  # the progress bar
    summary = json.loads(done.stdout)
    assert summary["published"] == 10
    wait_for(lambda: len(got) >= 10, 5.0, "ten replayed frames")
    assert {k for k, _, _ in got} == {KEYS.frame("cam9")}
    frames = [m.CameraFrame.decode(p) for _, p, _ in got]
    assert [f.seq for f in frames] == list(range(10, 20)) and {f.cam_id for f in frames} == {"cam9"}
    span_s = got[-1][2] - got[0][2]
    assert 0.9 / 4 * 0.8 < span_s < 0.9 / 4 + 0.15  # 0.9 s of recording at 4x


def test_replay_refuses_bad_arguments_with_a_reason(router, tmp_path):
    missing = subprocess.run(
        intercept_argv("replay", str(tmp_path / "nope.mcap")),
        cwd=REPO,
        env=router.env,
        capture_output=True,
        timeout=30,
    )
    assert missing.returncode == 2 and b"no such file" in missing.stderr
    rec = Recording(RecordingOptions(out_dir=tmp_path), KEYS)
    rec.write(KEYS.odom("r1"), _odom("r1", 1).encode(), 1)
    [path] = rec.close()
    bad = subprocess.run(
        intercept_argv("replay", str(path), "--remap", "cam0"),
        cwd=REPO,
        env=router.env,
        capture_output=True,
        timeout=30,
    )
    assert bad.returncode == 2 and b"expected OLD=NEW" in bad.stderr


def test_record_keeps_only_chosen_keys_splits_by_time_reports_drops_and_stops_after_duration(
    router, bus: Bus, tmp_path
):
    out = tmp_path / "rec"
    argv = intercept_argv(
        "record",
        "--keys",
        KEYS.odom("*"),
        "--out",
        str(out),
        "--split-s",
        "0.5",
        "--duration",
        "2.5",
        "--json",
        "--deployment",
        "cli test",
    )
    proc = subprocess.Popen(
        argv, cwd=REPO, env=child_env(router.endpoint), stdout=subprocess.PIPE, stderr=subprocess.PIPE
    )
    wait_for(lambda: bus.alive(KEYS.alive("recorder", f"record-{proc.pid}"), 0.5), 20.0, "the recorder")
    odom_pub = bus.publisher(KEYS.odom("r1"), m.Odometry)
    frame_pub = bus.publisher(KEYS.frame("cam0"), m.CameraFrame, "frame")
    sent = 0
    deadline = time.monotonic() + 1.5
    while time.monotonic() < deadline:
        odom_pub.put(_odom("r1", time.time_ns()))
        frame_pub.put(_frame("cam0", sent))
        sent += 1
        time.sleep(0.05)
    bus.session.put(KEYS.odom("r2"), b'{"type": "intercept.Odometry/1", "stamp_ns": "yesterday"}')
    out_s, err = proc.communicate(timeout=30)
    assert proc.returncode == 0, err.decode()[-2000:]
    summary = json.loads(out_s)
    assert summary["recorded"] == sent and summary["dropped"] == 1
    assert summary["dropped_by_reason"] == {"invalid intercept.Odometry/1": 1}
    assert set(summary["per_key"]) == {KEYS.odom("r1")}
    files = sorted(out.glob("*.mcap"))
    assert len(files) >= 3 and all(f.name.startswith("cli-test-") for f in files)
    assert b"dropped 1" in err and b"dropped intercept/robot/r2/odom: invalid intercept.Odometry/1" in err


def test_bench_recorder_prints_one_json_object_with_its_figures():
    done = subprocess.run(
        intercept_argv("bench", "recorder", "--json", "--seconds", "1"),
        cwd=REPO,
        capture_output=True,
        timeout=120,
    )
    assert done.returncode == 0, done.stderr.decode()[-2000:]
    result = json.loads(done.stdout)
    assert result["record_msgs_per_s"] > 0 and result["record_mb_per_s"] > 0
    assert result["peer_msgs_per_s"] > 0 and "mcap" in result["peer"]


def test_record_refuses_an_invalid_key_expression(router, tmp_path):
    done = subprocess.run(
        intercept_argv("record", "--keys", "intercept/**/**", "--out", str(tmp_path)),
        cwd=REPO,
        env=router.env,
        capture_output=True,
        timeout=30,
    )
    assert done.returncode == 2 and b"--keys" in done.stderr and not list(tmp_path.glob("*.mcap"))
