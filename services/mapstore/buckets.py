"""The published method's table: a grid of i × j pixel buckets, each a running average of ground x, y.

Lookup (pixel → ground) is the average of all non-empty buckets within `radius_px` (20 px) of the pixel; no
answer when there is none. Each bucket keeps the sums of the robot centres and radii it received, so the
near-edge shift (see `direction.py`) can be re-derived when the table's direction estimate improves:
bucket mean = Σcentre / n + (Σradius / n) · n̂(bucket).

Memory is fixed by the image size: 68 bytes per bucket (count, sums, n̂, three disc sums), e.g. 21 MB for a
640 × 480 camera at 1 px buckets, whatever the number of samples.
"""

from __future__ import annotations

import math

import cv2
import numpy as np
from scipy.spatial import cKDTree

from services.mapstore.direction import DirectionField


class BucketGrid:
    """Per-pixel (or per `bucket_px`) buckets, with each bucket's disc sums kept current for O(1) lookups."""

    def __init__(self, width: int, height: int, bucket_px: int = 1, radius_px: float = 20.0) -> None:
        self.width, self.height, self.bucket_px = width, height, bucket_px
        self.cols = (width + bucket_px - 1) // bucket_px
        self.rows = (height + bucket_px - 1) // bucket_px
        self.radius_px = radius_px
        shape = (self.rows, self.cols)
        self.count = np.zeros(shape, dtype=np.int32)
        self.sum_c = np.zeros((*shape, 2))
        self.sum_r = np.zeros(shape)
        self.n_hat = np.zeros((*shape, 2))
        # disc[:, r, c] = sums over the buckets within the radius of bucket (r, c) of: non-empty indicator,
        # mean x, mean y. Kept current on every add (a disc-shaped stamp), so a lookup is three reads.
        rb = radius_px / bucket_px
        self._reach = int(math.floor(rb))
        d = np.arange(-self._reach, self._reach + 1, dtype=float)
        self._kernel = (d[:, None] ** 2 + d[None, :] ** 2 <= rb * rb + 1e-9).astype(np.float64)
        self.disc = np.zeros((3, self.rows, self.cols))
        # Changes of bucket means not yet stamped into `disc`: (r, c) -> [d non-empty, d mean x, d mean y].
        # Applied at the next lookup, so ingest stays cheap and a lookup always sees every added sample.
        self._pending: dict[tuple[int, int], list[float]] = {}
        self._tree: cKDTree | None = None
        self._tree_dirty = 0
        self.samples = 0

    # ---------------------------------------------------------------------------------------- building
    def _index(self, u: float, v: float) -> tuple[int, int]:
        c = min(max(int(round(u / self.bucket_px)), 0), self.cols - 1)
        r = min(max(int(round(v / self.bucket_px)), 0), self.rows - 1)
        return r, c

    def _mean(self, r: int, c: int) -> tuple[float, float]:
        n = self.count[r, c]
        if n == 0:
            return 0.0, 0.0
        k = self.sum_r[r, c] / n
        return (
            self.sum_c[r, c, 0] / n + k * self.n_hat[r, c, 0],
            self.sum_c[r, c, 1] / n + k * self.n_hat[r, c, 1],
        )

    def add(self, u: float, v: float, centre_x: float, centre_y: float, radius_m: float) -> None:
        """Add one sample (contact pixel, robot centre, robot radius) to its bucket's running average."""
        r, c = self._index(u, v)
        was_empty = self.count[r, c] == 0
        ox, oy = self._mean(r, c)
        self.count[r, c] += 1
        self.sum_c[r, c, 0] += centre_x
        self.sum_c[r, c, 1] += centre_y
        self.sum_r[r, c] += radius_m
        nx, ny = self._mean(r, c)
        key = (r, c)
        d = self._pending.get(key)
        if d is None:
            self._pending[key] = [1.0 if was_empty else 0.0, nx - ox, ny - oy]
        else:
            d[0] += 1.0 if was_empty else 0.0
            d[1] += nx - ox
            d[2] += ny - oy
        if len(self._pending) >= 5000:  # bound the backlog when nobody looks up for a long time
            self.rebuild()
        self.samples += 1
        self._tree_dirty += 1

    def add_many(self, uv: np.ndarray, centres: np.ndarray, radii: np.ndarray) -> None:
        """Add N samples at once (then rebuilds the prefix sums)."""
        if len(uv) == 0:
            return
        c = np.clip(np.rint(uv[:, 0] / self.bucket_px).astype(np.int64), 0, self.cols - 1)
        r = np.clip(np.rint(uv[:, 1] / self.bucket_px).astype(np.int64), 0, self.rows - 1)
        np.add.at(self.count, (r, c), 1)
        np.add.at(self.sum_c, (r, c), centres)
        np.add.at(self.sum_r, (r, c), radii)
        self.samples += len(uv)
        self.rebuild()

    def set_direction(self, field: DirectionField) -> None:
        """Adopt a new near-edge direction estimate and recompute every bucket's mean."""
        rr, cc = np.meshgrid(np.arange(self.rows), np.arange(self.cols), indexing="ij")
        centres_px = np.column_stack([cc.ravel() * self.bucket_px, rr.ravel() * self.bucket_px]).astype(float)
        self.n_hat = field.at_many(centres_px).reshape(self.rows, self.cols, 2)
        self.rebuild()

    def _apply_pending(self) -> None:
        """Stamp the pending bucket changes into the disc sums (a full rebuild when there are many)."""
        if len(self._pending) > 1500:
            self.rebuild()
            return
        k = self._reach
        for (r, c), d in self._pending.items():
            r0, r1 = max(r - k, 0), min(r + k + 1, self.rows)
            c0, c1 = max(c - k, 0), min(c + k + 1, self.cols)
            stamp = self._kernel[r0 - r + k : r1 - r + k, c0 - c + k : c1 - c + k]
            self.disc[:, r0:r1, c0:c1] += np.asarray(d)[:, None, None] * stamp
        self._pending.clear()

    def rebuild(self) -> None:
        """Recompute the disc sums from the bucket sums (also removes accumulated rounding)."""
        self._pending.clear()
        n = self.count
        nz = n > 0
        safe = np.where(nz, n, 1)
        k = self.sum_r / safe
        means = self.sum_c / safe[..., None] + k[..., None] * self.n_hat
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
        centres: np.ndarray,
        radii: np.ndarray,
        field: DirectionField,
        bucket_px: int = 1,
        radius_px: float = 20.0,
    ) -> BucketGrid:
        """A grid built from arrays (used for held-out comparison)."""
        g = cls(width, height, bucket_px, radius_px)
        rr, cc = np.meshgrid(np.arange(g.rows), np.arange(g.cols), indexing="ij")
        centres_px = np.column_stack([cc.ravel() * bucket_px, rr.ravel() * bucket_px]).astype(float)
        g.n_hat = field.at_many(centres_px).reshape(g.rows, g.cols, 2)
        g.add_many(uv, centres, radii)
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
        n = self.count[rr, cc]
        k = self.sum_r[rr, cc] / n
        means = self.sum_c[rr, cc] / n[:, None] + k[:, None] * self.n_hat[rr, cc]
        self._tree = cKDTree(means)
        self._tree_px = np.column_stack([cc * self.bucket_px, rr * self.bucket_px]).astype(float)

    def occupied(self) -> int:
        """Number of non-empty buckets."""
        return int(np.count_nonzero(self.count))

    def memory_bytes(self) -> int:
        """Bytes held by the grid's arrays (fixed by the image size)."""
        return sum(a.nbytes for a in (self.count, self.sum_c, self.sum_r, self.n_hat, self.disc))
