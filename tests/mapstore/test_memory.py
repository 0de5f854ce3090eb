"""Memory stays bounded however long the store runs: fixed grids, a fixed reservoir, raw samples on disk."""

from __future__ import annotations

import gc
import tracemalloc

from services.mapstore import synthetic
from services.mapstore.core import CoreConfig, MapStore
from services.mapstore.storage import SampleStore
from services.mapstore.table import TableConfig


def _feed_laps(ms: MapStore, cam, laps: range) -> None:
    for lap in laps:
        msgs, _ = synthetic.feed(cam, n=1500, seed=lap, t0_ns=10**9 + lap * 10**12)
        for k in range(0, len(msgs), 100):
            ms.ingest(msgs[k : k + 100])
        del msgs


def _traced_after_refit(ms: MapStore) -> int:
    ms.tables["cam0"].refit()  # every array a refit replaces is replaced before measuring
    gc.collect()
    return tracemalloc.get_traced_memory()[0]


def test_memory_does_not_grow_with_the_number_of_samples(tmp_path):
    cam = synthetic.demo_camera()
    cfg = CoreConfig(table=TableConfig(reservoir_max=2000))
    ms = MapStore(SampleStore(tmp_path / "s.db", synchronous="NORMAL"), cfg)
    tracemalloc.start()
    try:
        _feed_laps(ms, cam, range(2))  # fills the reservoir
        table = ms.tables["cam0"]
        base = _traced_after_refit(ms)
        fixed = table.memory_bytes()
        _feed_laps(ms, cam, range(2, 5))  # 2.5x the samples
        grown = _traced_after_refit(ms) - base
    finally:
        tracemalloc.stop()
    assert ms.store.count() >= 3 * table.cfg.reservoir_max
    assert table.samples == ms.store.count()
    assert table.memory_bytes() <= 1.02 * fixed  # the fitted grids' shape follows the floor's extent only
    # ~4500 more samples; a per-sample leak of even 50 bytes would show as 225 kB.
    assert grown < 100_000, f"memory grew by {grown} bytes over 4500 samples"
    ms.store.close()
