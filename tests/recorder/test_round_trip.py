"""Round trip on real processes: live traffic -> `intercept record` -> MCAP -> `intercept replay` -> a fresh bus."""

from __future__ import annotations

import json
import subprocess
import threading
import time

import numpy as np
from mcap.reader import make_reader

from services.recorder.catalog import BY_TYPE
from services.runtime import Bus, BusConfig
from tests.conftest import RouterProcess
from tests.recorder.conftest import ATTACHMENTS, ROUNDTRIP_S, Recorded
from tests.recorder.helpers import bus_messages, per_key
from tests.support import REPO, child_env, free_port_number, intercept_argv, wait_for


def test_recording_holds_every_live_message_byte_identical_and_in_order(recorded: Recorded):
    assert recorded.summary["dropped"] == 0, recorded.summary["dropped_by_reason"]
    assert "dropped 0" in recorded.stderr
    in_file = [(k, p) for f in recorded.files for k, p, _, _ in bus_messages(f)]
    assert len(recorded.sent) > 20 * ROUNDTRIP_S
    assert per_key(in_file) == per_key(recorded.sent)
    assert recorded.summary["recorded"] == len(recorded.sent)


def test_file_is_valid_mcap_with_summary_chunk_index_schemas_metadata_and_attachments(recorded: Recorded):
    [path] = recorded.files
    with open(path, "rb") as f:
        reader = make_reader(f, validate_crcs=True)
        header = reader.get_header()
        summary = reader.get_summary()
        assert header.profile == "intercept"
        assert summary is not None and summary.statistics is not None and summary.chunk_indexes
        assert all(ci.compression == "zstd" for ci in summary.chunk_indexes)
        assert all(ci.message_index_offsets for ci in summary.chunk_indexes)
        for ch in summary.channels.values():
            schema = summary.schemas[ch.schema_id]
            assert schema.data, ch.topic
            if ch.metadata["intercept.role"] == "bus":
                assert schema.name in BY_TYPE
        [meta] = list(reader.iter_metadata())
        assert {"zenoh_version", "intercept_version", "python_version", "deployment"} <= set(meta.metadata)
        assert meta.metadata["zenoh_version"] == "1.10.2"
        atts = {a.name: a.data for a in reader.iter_attachments()}
        assert atts == {p.name: p.read_bytes() for p in ATTACHMENTS}
        count = sum(1 for _ in reader.iter_messages())
    assert count == summary.statistics.message_count
    topics = {c.topic for c in summary.channels.values()}
    assert "intercept/cam/cam0/frame#image" in topics and "intercept/robot/r1/pose#pose" in topics


def test_replay_into_a_fresh_bus_is_complete_byte_identical_ordered_and_on_time(recorded: Recorded, tmp_path):
    router = RouterProcess(port=free_port_number(), log_path=tmp_path / "router.log")
    router.start()
    bus = Bus(BusConfig(zenoh_connect=[router.endpoint]))
    received: list[tuple[str, bytes, int]] = []
    lock = threading.Lock()

    def on_sample(key: str, payload: bytes) -> None:
        t = time.perf_counter_ns()
        with lock:
            received.append((key, payload, t))

    try:
        bus.subscribe_raw(bus.keys.everything(), on_sample)
        time.sleep(0.3)
        argv = intercept_argv("replay", *map(str, recorded.files), "--json", "--no-progress")
        done = subprocess.run(
            argv, cwd=REPO, env=child_env(router.endpoint), capture_output=True, timeout=ROUNDTRIP_S + 60
        )
        assert done.returncode == 0, done.stderr.decode()[-3000:]
        wait_for(lambda: len(received) >= len(recorded.sent), 5.0, "every replayed message")
    finally:
        bus.close()
        router.stop()
    summary = json.loads(done.stdout)
    assert summary["published"] == len(recorded.sent) and summary["dropped"] == 0
    got = [(k, p) for k, p, _ in received]
    assert per_key(got) == per_key(recorded.sent)

    # timing, on the receiving side, relative to the first message: replay offset vs recorded offset
    tape = [(k, p, log) for f in recorded.files for k, p, log, _ in bus_messages(f)]
    log_by_key: dict[str, list[int]] = {}
    for k, _p, log in tape:
        log_by_key.setdefault(k, []).append(log)
    seen: dict[str, int] = {}
    pairs = []
    for k, _p, t in received:
        i = seen.get(k, 0)
        seen[k] = i + 1
        pairs.append((log_by_key[k][i], t))
    log0 = min(log for log, _ in pairs)
    t0 = min(t for _, t in pairs)
    offsets_ms = np.array([((t - t0) - (log - log0)) / 1e6 for log, t in pairs])
    # Timing is judged after the best constant alignment (the median offset): when the first message alone
    # reaches the subscriber late (a fresh route: 15-36 ms on the shared machine, with this code and with
    # fdb5dc6's), measuring from it would shift every other message by that much.
    errors_ms = np.abs(offsets_ms - np.median(offsets_ms))
    p95 = float(np.percentile(errors_ms, 95))
    print(f"replay timing error: p95 {p95:.2f} ms, max {errors_ms.max():.2f} ms over {len(pairs)} messages")
    assert p95 <= 20.0
