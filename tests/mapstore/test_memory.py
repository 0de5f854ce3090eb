"""Memory stays bounded however long the store runs: fixed grids, a fixed reservoir, raw samples on disk."""

from __future__ import annotations

import gc
import tracemalloc

from services.mapstore.core import CoreConfig, MapStore
from services.mapstore.storage import SampleStore
from services.mapstore.table import TableConfig
from sim import mapstore_synthetic as synthetic


def _feed_laps(ms: MapStore, cam, laps: range) -> None:
    for lap in laps:
        msgs, _ = synthetic.feed(cam, n=1000, seed=lap, t0_ns=10**9 + lap * 10**12)
        for k in range(0, len(msgs), 100):
            ms.ingest(msgs[k : k + 100])
        del msgs


def _traced_after_refit(ms: MapStore) -> int:
    ms.refit_all()  # every array a refit replaces is replaced before measuring
    ms.tables["cam0"].buckets.lookup(0.0, 0.0)  # and the (bounded) backlog of bucket changes is applied
    gc.collect()
    return tracemalloc.get_traced_memory()[0]


def test_memory_does_not_grow_with_the_number_of_samples(tmp_path):
    cam = synthetic.demo_camera()
    cfg = CoreConfig(table=TableConfig(reservoir_max=1500))
    ms = MapStore(SampleStore(tmp_path / "s.db", synchronous="NORMAL"), cfg)
    tracemalloc.start()
    try:
        _feed_laps(ms, cam, range(2))  # fills the reservoir
        table = ms.tables["cam0"]
        base = _traced_after_refit(ms)
        fixed = table.memory_bytes()
        _feed_laps(ms, cam, range(2, 5))
        grown_1 = _traced_after_refit(ms) - base
        n_1 = ms.store.count()
        _feed_laps(ms, cam, range(5, 8))
        grown_2 = _traced_after_refit(ms) - base
    finally:
        tracemalloc.stop()
    n_2 = ms.store.count()
    assert n_2 - n_1 >= 2 * table.cfg.reservoir_max
    assert table.samples == n_2
    assert table.memory_bytes() <= 1.02 * fixed  # the fitted grids' shape follows the floor's extent only
    # No per-sample term: ~3000 more samples cost nothing more (a 50-byte-per-sample leak would be 150 kB).
    # What moves a little is the fitted inverse grid, whose shape follows the floor area seen so far.
    assert grown_1 < 200_000, f"memory grew by {grown_1} bytes by {n_1} samples"
    assert grown_2 - grown_1 < 50_000, f"memory grew by {grown_2 - grown_1} bytes over {n_2 - n_1} samples"
    ms.store.close()
