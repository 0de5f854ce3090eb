"""The sample file: committed before acknowledged, kill -9 loses nothing acknowledged, reload on start."""

from __future__ import annotations

import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from services.mapstore.core import MapStore
from services.mapstore.storage import SampleRow, SampleStore
from tests.mapstore.helpers import fed_store
from tests.support import REPO


def _row(i: int) -> SampleRow:
    return SampleRow("cam0", "r1", 10.0 + i, 20.0, 1.0, 2.0, 0.5, 0.25, 1.1, 2.2, 1000 + i, 999 + i, 0.9, 0.8)


def test_store_uses_wal_and_full_sync(tmp_path):
    s = SampleStore(tmp_path / "s.db")
    assert s._db.execute("PRAGMA journal_mode").fetchone()[0] == "wal"
    assert s._db.execute("PRAGMA synchronous").fetchone()[0] == 2  # FULL
    s.close()


def test_appended_rows_are_visible_to_another_connection_at_once(tmp_path):
    s = SampleStore(tmp_path / "s.db")
    rows = s.append([_row(i) for i in range(3)])
    assert [r.sample_id for r in rows] == [1, 2, 3]
    other = SampleStore(tmp_path / "s.db")  # a second reader sees only committed data
    assert other.count("cam0") == 3
    assert other.rows("cam0")[2] == rows[2]
    other.close()
    s.close()


def test_kill_9_during_ingest_loses_no_acknowledged_sample(tmp_path):
    db = tmp_path / "s.db"
    batch = 8
    proc = subprocess.Popen(
        [sys.executable, "-m", "tests.mapstore.durability_child", str(db), str(batch)],
        cwd=REPO,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        last = 0
        deadline = time.monotonic() + 30
        while last < 600:
            line = proc.stdout.readline()
            if not line:
                pytest.fail(f"child exited early: {proc.stderr.read()[-2000:]}")
            last = int(line.split()[1])
            assert time.monotonic() < deadline, "child too slow"
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=10)
        rest = proc.stdout.read().split()  # whatever it printed before it died
        acked = int(rest[-1]) if rest else last
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(timeout=10)
    assert proc.returncode == -signal.SIGKILL
    s = SampleStore(db)
    stored = s.count()
    # Every acknowledged sample is there; at most the one batch committed but not yet acknowledged is extra.
    assert acked <= stored <= acked + batch
    ids = [r.sample_id for r in s.rows(limit=stored)]
    assert ids == list(range(1, stored + 1))
    s.close()


def test_tables_reload_from_the_file_and_answer_the_same(tmp_path):
    ms, _ = fed_store(tmp_path / "s.db", n=1500)
    before = [ms.pixel_to_ground("cam0", u, v) for u, v in [(320, 400), (150, 300), (500, 350)]]
    n = ms.store.count()
    ms.store.close()
    again = MapStore(SampleStore(tmp_path / "s.db"))
    assert again.load() == n
    after = [again.pixel_to_ground("cam0", u, v) for u, v in [(320, 400), (150, 300), (500, 350)]]
    for a, b in zip(before, after, strict=True):
        assert a.known == b.known
        if a.known:
            assert np.allclose(a.point, b.point, atol=1e-9)
            assert a.method == b.method
    again.store.close()
