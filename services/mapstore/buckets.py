"""The published method's table: a grid of i × j pixel buckets, each a running average of ground x, y.

Lookup (pixel → ground) is the average of all non-empty buckets within `radius_px` (20 px) of the pixel; no
answer when there is none. The samples' ground points are the near-edge points (see `direction.py`); when the
table's direction estimate changes, the table rebuilds the grid from the sample file.

Memory is fixed by the image size: 44 bytes per bucket (count, two sums, three disc sums), e.g. 13.5 MB for a
640 × 480 camera at 1 px buckets, whatever the number of samples.
"""

from __future__ import annotations

import math

import cv2
import numpy as np
from scipy.spatial import cKDTree


class BucketGrid:
    """Per-pixel (or per `bucket_px`) buckets, with each bucket's disc sums kept current for O(1) lookups."""

    def __init__(self, width: int, height: int, bucket_px: int = 1, radius_px: float = 20.0) -> None:
        self.width, self.height, self.bucket_px = width, height, bucket_px
        self.cols = (width + bucket_px - 1) // bucket_px
        self.rows = (height + bucket_px - 1) // bucket_px
        self.radius_px = radius_px
        shape = (self.rows, self.cols)
        self.count = np.zeros(shape, dtype=np.int32)
        self.sum_g = np.zeros((*shape, 2))
        # disc[:, r, c] = sums over the buckets within the radius of bucket (r, c) of: non-empty indicator,
        # mean x, mean y. A lookup is three reads.
        rb = radius_px / bucket_px
        self._reach = int(math.floor(rb))
        d = np.arange(-self._reach, self._reach + 1, dtype=float)
        self._kernel = (d[:, None] ** 2 + d[None, :] ** 2 <= rb * rb + 1e-9).astype(np.float64)
        self.disc = np.zeros((3, self.rows, self.cols))
        # Changes of bucket means not yet stamped into `disc`: (r, c, d non-empty, d mean x, d mean y).
        # Applied at the next lookup, so ingest stays cheap and a lookup always sees every added sample.
        self._pending: list[tuple[int, int, float, float, float]] = []
        self._tree: cKDTree | None = None
        self._tree_dirty = 0
        self.samples = 0

    # ---------------------------------------------------------------------------------------- building
    def _index(self, u: float, v: float) -> tuple[int, int]:
        c = min(max(int(round(u / self.bucket_px)), 0), self.cols - 1)
        r = min(max(int(round(v / self.bucket_px)), 0), self.rows - 1)
        return r, c

    def _mean(self, r: int, c: int) -> tuple[float, float]:
        n = int(self.count[r, c])
        if n == 0:
            return 0.0, 0.0
        gx, gy = self.sum_g[r, c].tolist()
        return gx / n, gy / n

    def add(self, u: float, v: float, ground_x: float, ground_y: float) -> None:
        """Add one sample (contact pixel, the ground point it sees) to its bucket's running average."""
        r, c = self._index(u, v)
        was_empty = self.count[r, c] == 0
        ox, oy = self._mean(r, c)
        self.count[r, c] += 1
        self.sum_g[r, c] += (ground_x, ground_y)
        nx, ny = self._mean(r, c)
        self._pending.append((r, c, 1.0 if was_empty else 0.0, nx - ox, ny - oy))
        if len(self._pending) >= 10_000:  # bound the backlog (~1 MB) when nobody looks up for a long time
            self.rebuild()
        self.samples += 1
        self._tree_dirty += 1

    def add_many(self, uv: np.ndarray, ground: np.ndarray) -> None:
        """Add N samples at once (then rebuilds the disc sums)."""
        if len(uv) == 0:
            return
        c = np.clip(np.rint(uv[:, 0] / self.bucket_px).astype(np.int64), 0, self.cols - 1)
        r = np.clip(np.rint(uv[:, 1] / self.bucket_px).astype(np.int64), 0, self.rows - 1)
        np.add.at(self.count, (r, c), 1)
        np.add.at(self.sum_g, (r, c), ground)
        self.samples += len(uv)
        self.rebuild()

    def clear(self) -> None:
        """Empty every bucket (before a rebuild from the sample file)."""
        self.count[:] = 0
        self.sum_g[:] = 0.0
        self.disc[:] = 0.0
        self._pending.clear()
        self.samples = 0
        self._tree = None

    def _apply_pending(self) -> None:
        """Stamp the pending bucket changes into the disc sums (a full rebuild when there are many)."""
        if len(self._pending) > 1500:
            self.rebuild()
            return
        k = self._reach
        for r, c, dn, dx, dy in self._pending:
            r0, r1 = max(r - k, 0), min(r + k + 1, self.rows)
            c0, c1 = max(c - k, 0), min(c + k + 1, self.cols)
            stamp = self._kernel[r0 - r + k : r1 - r + k, c0 - c + k : c1 - c + k]
            self.disc[:, r0:r1, c0:c1] += np.array((dn, dx, dy))[:, None, None] * stamp
        self._pending.clear()

    def rebuild(self) -> None:
        """Recompute the disc sums from the bucket sums (also removes accumulated rounding)."""
        self._pending.clear()
        nz = self.count > 0
        means = self.sum_g / np.where(nz, self.count, 1)[..., None]
        means[~nz] = 0.0
        for i, layer in enumerate((nz.astype(np.float64), means[..., 0], means[..., 1])):
            self.disc[i] = cv2.filter2D(layer, cv2.CV_64F, self._kernel, borderType=cv2.BORDER_CONSTANT)
        self.disc[0] = np.rint(self.disc[0])
        self._tree_dirty += 1

    @classmethod
    def from_samples(
        cls,
        width: int,
        height: int,
        uv: np.ndarray,
        ground: np.ndarray,
        bucket_px: int = 1,
        radius_px: float = 20.0,
    ) -> BucketGrid:
        """A grid built from arrays (used for held-out comparison)."""
        g = cls(width, height, bucket_px, radius_px)
        g.add_many(uv, ground)
        return g

    # ---------------------------------------------------------------------------------------- lookup
    def lookup(self, u: float, v: float) -> tuple[float, float, int] | None:
        """Pixel → (x m, y m, buckets averaged), or None when no bucket lies within the radius."""
        if self._pending:
            self._apply_pending()
        r = min(max(int(round(v / self.bucket_px)), 0), self.rows - 1)
        c = min(max(int(round(u / self.bucket_px)), 0), self.cols - 1)
        n, sx, sy = self.disc[:, r, c].tolist()
        if n < 0.5:
            return None
        return sx / n, sy / n, int(round(n))

    def lookup_many(self, uv: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """N pixels → (N x 2 ground, N buckets averaged); rows with 0 buckets are NaN (unknown)."""
        if self._pending:
            self._apply_pending()
        r = np.clip(np.rint(uv[:, 1] / self.bucket_px).astype(np.int64), 0, self.rows - 1)
        c = np.clip(np.rint(uv[:, 0] / self.bucket_px).astype(np.int64), 0, self.cols - 1)
        n, sx, sy = self.disc[:, r, c]
        known = n > 0.5
        out = np.full((len(uv), 2), np.nan)
        out[known, 0] = sx[known] / n[known]
        out[known, 1] = sy[known] / n[known]
        return out, np.rint(n).astype(np.int64)

    def ground_to_pixel(self, x: float, y: float, radius_m: float = 0.05) -> tuple[float, float, int] | None:
        """Ground → the mean pixel of buckets whose mean lies within `radius_m`; None when there is none."""
        if self._tree is None or self._tree_dirty > 500:
            self._build_tree()
        if self._tree is None:
            return None
        idx = self._tree.query_ball_point((x, y), radius_m)
        if not idx:
            return None
        px = self._tree_px[idx]
        return float(px[:, 0].mean()), float(px[:, 1].mean()), len(idx)

    def _build_tree(self) -> None:
        rr, cc = np.nonzero(self.count)
        self._tree_dirty = 0
        if len(rr) == 0:
            self._tree = None
            return
        self._tree = cKDTree(self.sum_g[rr, cc] / self.count[rr, cc][:, None])
        self._tree_px = np.column_stack([cc * self.bucket_px, rr * self.bucket_px]).astype(float)

    def occupied(self) -> int:
        """Number of non-empty buckets."""
        return int(np.count_nonzero(self.count))

    def memory_bytes(self) -> int:
        """Bytes held by the grid's arrays (fixed by the image size)."""
        return sum(a.nbytes for a in (self.count, self.sum_g, self.disc))
