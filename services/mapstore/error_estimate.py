"""How wrong a camera's table is, region by region, measured against fresh sightings it has not learned yet.

Before a new sighting is added, the table is asked for the ground point of the sighting's pixel; the distance
to the sighting's own ground point is a held-out residual (the sample has never been part of the fit). Each
region of the image keeps the last `window` residuals since the table was last refitted, and its estimate is
their median: robust to the odd wrong sighting, and quick to follow when the table goes wrong there. The residual includes the sightings' own
noise (contact pixel, pose), so on a good table the estimate is a few centimetres, not zero.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class ErrorConfig:
    """Regions and how much each remembers."""

    region_px: int = 40
    """side of a square image region, px"""
    window: int = 32
    """residuals kept per region (the estimate is their median)"""
    min_residuals: int = 8
    """a region says nothing with fewer residuals than this"""


class ErrorEstimate:
    """Per-region running median of held-out residuals for one camera's table (fixed memory: a ring of
    `window` float32 residuals per region, allocated up front)."""

    def __init__(self, width: int, height: int, cfg: ErrorConfig = ErrorConfig()) -> None:
        self.width, self.height, self.cfg = width, height, cfg
        self.cols = (width + cfg.region_px - 1) // cfg.region_px
        self.rows = (height + cfg.region_px - 1) // cfg.region_px
        n = self.cols * self.rows
        self._ring = np.zeros((n, cfg.window), np.float32)
        self._count = np.zeros(n, np.int64)  # residuals ever noted per region (the ring holds the last)

    def _region(self, u: float, v: float) -> int | None:
        if not (0 <= u < self.width and 0 <= v < self.height):
            return None
        return int(v // self.cfg.region_px) * self.cols + int(u // self.cfg.region_px)

    def _window(self, region: int) -> np.ndarray:
        return self._ring[region, : min(int(self._count[region]), self.cfg.window)]

    def note(self, u: float, v: float, residual_m: float) -> None:
        """A fresh sighting at pixel (u, v) lay `residual_m` from the table's answer there."""
        region = self._region(u, v)
        if region is None or not np.isfinite(residual_m):
            return
        self._ring[region, self._count[region] % self.cfg.window] = residual_m
        self._count[region] += 1

    def at(self, u: float, v: float) -> float | None:
        """The estimate for the region of pixel (u, v), m (None while it has too few residuals)."""
        region = self._region(u, v)
        if region is None or self._count[region] < self.cfg.min_residuals:
            return None
        return float(np.median(self._window(region)))

    def at_many(self, uv: np.ndarray) -> np.ndarray:
        """The estimates at N pixels (N x 2), m; NaN where a region has too few residuals or off the image."""
        medians = np.full(len(self._count), np.nan)
        for r in np.nonzero(self._count >= self.cfg.min_residuals)[0]:
            medians[r] = np.median(self._window(r))
        uv = np.asarray(uv, dtype=np.float64).reshape(-1, 2)
        inside = (uv[:, 0] >= 0) & (uv[:, 0] < self.width) & (uv[:, 1] >= 0) & (uv[:, 1] < self.height)
        out = np.full(len(uv), np.nan)
        k = self.cfg.region_px
        cells = (uv[inside, 1] // k).astype(np.int64) * self.cols + (uv[inside, 0] // k).astype(np.int64)
        out[inside] = medians[cells]
        return out

    def overall(self) -> float | None:
        """The median over the regions that have an estimate, m (None when none has)."""
        ready = np.nonzero(self._count >= self.cfg.min_residuals)[0]
        if not len(ready):
            return None
        return float(np.median([np.median(self._window(r)) for r in ready]))

    def reset(self) -> None:
        """Forget every residual (the table was refitted: they measured the table it was)."""
        self._count[:] = 0

    def memory_bytes(self) -> int:
        """Bytes held (fixed by the image size and the window)."""
        return self._ring.nbytes + self._count.nbytes
