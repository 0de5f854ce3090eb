"""Shared builders for the mapping-store tests: a store fed from a known synthetic camera."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from services.mapstore.core import CoreConfig, MapStore
from services.mapstore.storage import SampleStore
from sim import mapstore_synthetic as synthetic
from sim.world import CameraSpec


def fed_store(
    path: Path,
    cam: CameraSpec | None = None,
    n: int = 4500,
    seed: int = 1,
    wrong_frac: float = 0.0,
    bounds=(0.3, 7.7, 0.3, 5.7),
    cfg: CoreConfig | None = None,
    batch: int = 50,
) -> tuple[MapStore, CameraSpec]:
    """A MapStore on a fresh file, fed `n` frames of wander in view of `cam`, then refitted."""
    cam = cam or synthetic.demo_camera()
    msgs, _ = synthetic.feed(cam, n=n, seed=seed, wrong_frac=wrong_frac, bounds=bounds)
    ms = MapStore(SampleStore(path), cfg or CoreConfig())
    for k in range(0, len(msgs), batch):
        ms.ingest(msgs[k : k + batch])
    ms.flush()
    ms.refit_all()
    return ms, cam


def click_errors(ms: MapStore, cam: CameraSpec, method: str, bounds=(0.3, 7.7, 0.3, 5.7)):
    """Errors (m) of pixel → ground on a grid of floor pixels vs. the truth, and the answered fraction."""
    uv, truth = synthetic.floor_pixels(cam, 8, bounds)
    est, _ = ms.tables[cam.id].pixel_to_ground_many(uv, method)
    err = np.hypot(*(est - truth).T)
    known = np.isfinite(err)
    return err[known], float(known.mean())
