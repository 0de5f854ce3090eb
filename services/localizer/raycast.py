"""Ray casting against a prior map's wall segments: exact, and by a precomputed range table.

Both casters answer the same question — for sensor poses (x_m, y_m, heading_rad), the range to the first
wall along the beam, clipped to the sonar's maximum — so the particle filter can use either.

- `ExactCaster`: ray–segment intersection against every `PriorMap.segments()` edge, vectorized as one matrix
  product per batch (the cross products split into per-ray and per-segment factors).
- `TableCaster`: nearest-cell look-up in a (x, y, θ) grid of ranges built once per map with the exact caster
  and cached on disk, keyed by the map's segment content and the table's resolution.

A sonar beam is a cone; with `cone_rad > 0` the range is the nearest wall anywhere in the cone (the exact
caster fans `cone_rays` rays across it, the table takes a running minimum over its θ bins).
"""

from __future__ import annotations

import hashlib
import json
import math
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

import numpy as np
from scipy.ndimage import minimum_filter1d

TABLE_FORMAT_VERSION = 2
_MAX_PAIRS_PER_BATCH = 2_000_000  # rays x segments per matrix product, bounds memory (~100 MB of temporaries)


class Caster(Protocol):
    """What the particle filter needs from a ray caster."""

    max_range_m: float

    def cast(self, x_m: np.ndarray, y_m: np.ndarray, heading_rad: np.ndarray) -> np.ndarray:
        """Ranges in metres (clipped to `max_range_m`) for sensor poses given as equal-shaped arrays."""
        ...

    def cast_poses(self, poses: np.ndarray, mounts: np.ndarray) -> np.ndarray:
        """Ranges (P, B) for robot poses (P, 3) and sensor mounting poses (B, 3) in the robot frame."""
        ...

    def cast_poses_mm(self, poses: np.ndarray, mounts: np.ndarray) -> np.ndarray:
        """`cast_poses` in whole millimetres (an integer array)."""
        ...


def sensor_poses(poses: np.ndarray, mounts: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Map-frame sensor positions and headings (P, B) for robot poses (P, 3) and mounts (B, 3).

    Computed as (B, P) (numpy broadcasts far faster with the long axis innermost) and returned transposed."""
    x, y, th = poses[:, 0], poses[:, 1], poses[:, 2]
    c, s = np.cos(th), np.sin(th)
    mx, my, mh = mounts[:, 0:1], mounts[:, 1:2], mounts[:, 2:3]
    return (x + c * mx - s * my).T, (y + s * mx + c * my).T, (th + mh).T


def segment_factors(segments: np.ndarray) -> np.ndarray:
    """Per-segment factors of the ray–segment cross products, (3·S, 6) float32 (see `cast_rays`)."""
    seg = np.asarray(segments, dtype=np.float64).reshape(-1, 4)
    ax, ay, bx, by = (seg[:, i] for i in range(4))
    ex, ey = bx - ax, by - ay
    zero, one = np.zeros(len(seg)), np.ones(len(seg))
    # Columns multiply the ray factors [1, px, py, dx, dy, k] with k = p × d.
    rows = np.concatenate(
        [
            np.stack([ax * ey - ay * ex, -ey, ex, zero, zero, zero]),  # (a − p) × e
            np.stack([zero, zero, zero, -ay, ax, -one]),  # (a − p) × d = a × d − p × d
            np.stack([zero, zero, zero, ey, -ex, zero]),  # d × e
        ],
        axis=1,
    )
    return np.ascontiguousarray(rows.T, dtype=np.float32)


def cast_rays(
    segments: np.ndarray,
    x_m: np.ndarray,
    y_m: np.ndarray,
    heading_rad: np.ndarray,
    max_range_m: float,
    factors: np.ndarray | None = None,
    max_incidence_rad: float | None = None,
    no_echo_m: float | None = None,
) -> np.ndarray:
    """Exact distance from each ray origin along its heading to the nearest segment, clipped to max_range_m.

    With `max_incidence_rad`, a ray whose nearest wall is met more obliquely than that reflects away
    (specular) and reads `no_echo_m` (default max_range_m; pass inf to take a minimum over a cone later).

    Ray p + t·d (t > 0) meets segment a + u·e (0 ≤ u ≤ 1) at t = ((a − p) × e) / (d × e) and
    u = ((a − p) × d) / (d × e). Both numerators and the denominator are sums of a per-ray factor times a
    per-segment factor, so one (3·segments × 6) @ (6 × rays) product gives all three for every pair.
    Pass `factors = segment_factors(segments)` to skip recomputing them.
    """
    shape = np.shape(x_m)
    px = np.ravel(x_m).astype(np.float64)
    py = np.ravel(y_m).astype(np.float64)
    th = np.ravel(heading_rad).astype(np.float64)
    n_seg = len(segments)
    out = np.full(px.shape, max_range_m, dtype=np.float64)
    if n_seg == 0 or px.size == 0:
        return out.reshape(shape)
    if factors is None:
        factors = segment_factors(segments)
    batch = max(1, _MAX_PAIRS_PER_BATCH // n_seg)
    for start in range(0, px.size, batch):
        sl = slice(start, start + batch)
        th32 = th[sl].astype(np.float32)
        dx, dy = np.cos(th32).astype(np.float64), np.sin(th32).astype(np.float64)
        rays = np.stack([np.ones_like(dx), px[sl], py[sl], dx, dy, px[sl] * dy - py[sl] * dx]).astype(
            np.float32
        )
        # (3·S, rays): t numerators, u numerators, denominators. einsum, not @: BLAS threads on these thin
        # products cost 5x the CPU on a busy machine.
        prod = np.einsum("ij,jk->ik", factors, rays)
        t, u, inv_den = prod[:n_seg], prod[n_seg : 2 * n_seg], prod[2 * n_seg :]
        with np.errstate(divide="ignore", invalid="ignore"):
            np.reciprocal(inv_den, out=inv_den)
            np.multiply(t, inv_den, out=t)
            np.multiply(u, inv_den, out=u)
            miss = (t <= 1e-6) | (u < 0.0) | (u > 1.0) | np.isnan(t)
        np.putmask(t, miss, max_range_m)
        if max_incidence_rad is None:
            out[sl] = t.min(axis=0)
            continue
        nearest = t.argmin(axis=0)
        rng_m = np.take_along_axis(t, nearest[None], axis=0)[0].astype(np.float64)
        e = segments[nearest, 2:4] - segments[nearest, 0:2]
        cos_inc = np.abs(dx * e[:, 1] - dy * e[:, 0]) / np.maximum(np.hypot(e[:, 0], e[:, 1]), 1e-12)
        specular = (cos_inc < math.cos(max_incidence_rad)) & (rng_m < max_range_m)
        out[sl] = np.where(specular, max_range_m if no_echo_m is None else no_echo_m, rng_m)
    return np.where(np.isinf(out), out, np.minimum(out, max_range_m)).reshape(shape)


def cone_offsets_rad(cone_rad: float, cone_rays: int) -> np.ndarray:
    """Headings (relative to the beam axis) of the rays fanned across a cone; [0] for a single ray."""
    if cone_rad <= 0 or cone_rays <= 1:
        return np.zeros(1)
    return np.linspace(-cone_rad / 2, cone_rad / 2, cone_rays)


class ExactCaster:
    """Exact ray–segment casting against every map segment (optionally a fan of rays per beam)."""

    def __init__(
        self,
        segments: np.ndarray,
        max_range_m: float,
        cone_rad: float = 0.0,
        cone_rays: int = 1,
        max_incidence_rad: float | None = None,
    ):
        self.segments = np.asarray(segments, dtype=np.float64).reshape(-1, 4)
        self.factors = segment_factors(self.segments)
        self.max_range_m = float(max_range_m)
        self.offsets_rad = cone_offsets_rad(cone_rad, cone_rays)
        self.max_incidence_rad = max_incidence_rad

    def cast(self, x_m: np.ndarray, y_m: np.ndarray, heading_rad: np.ndarray) -> np.ndarray:
        """Ranges in metres: the nearest echo over the cone's rays (max range if none returns)."""
        x_m, y_m, heading_rad = np.broadcast_arrays(x_m, y_m, heading_rad)
        inc = self.max_incidence_rad
        if len(self.offsets_rad) == 1:
            return cast_rays(self.segments, x_m, y_m, heading_rad, self.max_range_m, self.factors, inc)
        fan = heading_rad[..., None] + self.offsets_rad
        xs = np.broadcast_to(x_m[..., None], fan.shape)
        ys = np.broadcast_to(y_m[..., None], fan.shape)
        ranges = cast_rays(self.segments, xs, ys, fan, self.max_range_m, self.factors, inc, np.inf).min(
            axis=-1
        )
        return np.minimum(ranges, self.max_range_m)

    def cast_poses(self, poses: np.ndarray, mounts: np.ndarray) -> np.ndarray:
        """Ranges (P, B) from each robot pose's sensors."""
        return self.cast(*sensor_poses(poses, mounts))

    def cast_poses_mm(self, poses: np.ndarray, mounts: np.ndarray) -> np.ndarray:
        """Ranges (P, B) in whole millimetres."""
        return np.rint(self.cast_poses(poses, mounts) * 1000.0).astype(np.int32)


@dataclass(frozen=True)
class TableSpec:
    """The grid of a range table: cell centres at x0 + i·res (i < nx), y0 + j·res, θ = k·2π/n_theta."""

    x0_m: float
    y0_m: float
    res_m: float
    nx: int
    ny: int
    n_theta: int
    max_range_m: float
    cone_rad: float
    max_incidence_rad: float | None = None

    @classmethod
    def for_bounds(
        cls,
        bounds: tuple[float, float, float, float],
        res_m: float,
        n_theta: int,
        max_range_m: float,
        cone_rad: float,
        max_incidence_rad: float | None = None,
    ) -> TableSpec:
        """A grid covering (xmin, ymin, xmax, ymax) with cells of res_m."""
        xmin, ymin, xmax, ymax = bounds
        nx = int(math.ceil((xmax - xmin) / res_m)) + 1
        ny = int(math.ceil((ymax - ymin) / res_m)) + 1
        return cls(xmin, ymin, res_m, nx, ny, n_theta, max_range_m, cone_rad, max_incidence_rad)


def table_key(segments: np.ndarray, spec: TableSpec) -> str:
    """Content hash naming a table: the map's segments plus everything that shapes the table."""
    h = hashlib.sha256()
    h.update(np.ascontiguousarray(segments, dtype=np.float64).tobytes())
    h.update(json.dumps([TABLE_FORMAT_VERSION, spec.__dict__], sort_keys=True).encode())
    return h.hexdigest()[:20]


def build_table(segments: np.ndarray, spec: TableSpec) -> np.ndarray:
    """Ranges in millimetres (uint16), shape (nx, ny, n_theta), by exact casting from every cell centre."""
    xs = spec.x0_m + spec.res_m * np.arange(spec.nx)
    ys = spec.y0_m + spec.res_m * np.arange(spec.ny)
    thetas = 2 * math.pi * np.arange(spec.n_theta) / spec.n_theta
    gx, gy = np.meshgrid(xs, ys, indexing="ij")
    cells_x, cells_y = gx.ravel(), gy.ravel()
    table = np.empty((cells_x.size, spec.n_theta), dtype=np.uint16)
    rows_per_chunk = max(1, 200_000 // spec.n_theta)
    for start in range(0, cells_x.size, rows_per_chunk):
        sl = slice(start, start + rows_per_chunk)
        n = cells_x[sl].size
        ranges = cast_rays(
            segments,
            np.repeat(cells_x[sl], spec.n_theta),
            np.repeat(cells_y[sl], spec.n_theta),
            np.tile(thetas, n),
            spec.max_range_m,
            max_incidence_rad=spec.max_incidence_rad,
            no_echo_m=np.inf,
        ).reshape(n, spec.n_theta)
        if spec.cone_rad > 0:
            half_bins = int(round(spec.cone_rad / 2 / (2 * math.pi / spec.n_theta)))
            ranges = minimum_filter1d(ranges, size=2 * half_bins + 1, axis=1, mode="wrap")
        table[sl] = np.round(np.minimum(ranges, spec.max_range_m) * 1000.0).astype(np.uint16)
    return table.reshape(spec.nx, spec.ny, spec.n_theta)


DEFAULT_CACHE_DIR = "var/cache/localizer"  # range tables of the service and the evaluations


def load_or_build_table(segments: np.ndarray, spec: TableSpec, cache_dir: str | Path | None) -> np.ndarray:
    """The table for (segments, spec): read from cache_dir if present, else built and written there."""
    if cache_dir is None:
        return build_table(segments, spec)
    cache = Path(cache_dir)
    path = cache / f"raytable-{table_key(segments, spec)}.npy"
    if path.exists():
        try:
            table = np.load(path, mmap_mode=None, allow_pickle=False)
            if table.shape == (spec.nx, spec.ny, spec.n_theta) and table.dtype == np.uint16:
                return table
        except (OSError, ValueError):
            pass  # a damaged cache file is rebuilt below
    table = build_table(segments, spec)
    cache.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(f".{os.getpid()}.tmp")
    with open(tmp, "wb") as f:
        np.save(f, table, allow_pickle=False)
    os.replace(tmp, path)  # atomic: concurrent builders never see a half-written table
    return table


class TableCaster:
    """Nearest-cell look-up of ranges in a precomputed (x, y, θ) table."""

    def __init__(
        self,
        segments: np.ndarray,
        bounds: tuple[float, float, float, float],
        max_range_m: float,
        res_m: float = 0.05,
        n_theta: int = 256,
        cone_rad: float = 0.0,
        cache_dir: str | Path | None = None,
        max_incidence_rad: float | None = None,
    ):
        self.spec = TableSpec.for_bounds(bounds, res_m, n_theta, max_range_m, cone_rad, max_incidence_rad)
        self.max_range_m = float(max_range_m)
        self.table = load_or_build_table(np.asarray(segments, dtype=np.float64), self.spec, cache_dir)
        self._flat = self.table.reshape(-1)
        self._inv_res = 1.0 / res_m
        self._theta_scale = n_theta / (2 * math.pi)
        self._theta_mask = n_theta - 1 if n_theta & (n_theta - 1) == 0 else 0

    @property
    def nbytes(self) -> int:
        """Table size in bytes."""
        return int(self.table.nbytes)

    def cast(self, x_m: np.ndarray, y_m: np.ndarray, heading_rad: np.ndarray) -> np.ndarray:
        """Ranges in metres from the nearest table cell and θ bin (positions off the grid are clamped)."""
        s = self.spec
        fx = (x_m - s.x0_m) * self._inv_res + 0.5
        fy = (y_m - s.y0_m) * self._inv_res + 0.5
        np.clip(fx, 0, s.nx - 1, out=fx)
        np.clip(fy, 0, s.ny - 1, out=fy)
        # A multiple of 2π large enough to make every heading positive, so truncation is floor.
        k = (heading_rad * self._theta_scale + (0.5 + 64 * s.n_theta)).astype(np.intp)
        if self._theta_mask:
            np.bitwise_and(k, self._theta_mask, out=k)  # n_theta a power of two: far cheaper than %
        else:
            np.remainder(k, s.n_theta, out=k)
        idx = fx.astype(np.intp) * (s.ny * s.n_theta) + fy.astype(np.intp) * s.n_theta + k
        return self._flat[idx] * np.float32(0.001)

    def cast_poses(self, poses: np.ndarray, mounts: np.ndarray) -> np.ndarray:
        """Ranges (P, B) in metres from each robot pose's sensors."""
        return self.cast_poses_mm(poses, mounts) * np.float32(0.001)

    def cast_poses_mm(self, poses: np.ndarray, mounts: np.ndarray) -> np.ndarray:
        """Ranges (P, B) in mm (uint16, as stored) from each robot pose's sensors: `cast` fused with the
        mounting transform, in grid units and float32 / int32.

        Computed as (B, P) — the long axis innermost, which numpy broadcasts several times faster — and
        returned transposed (a view)."""
        s = self.spec
        th = poses[:, 2].astype(np.float32)
        # Positions as complex numbers in grid units: sensor = base + e^{iθ} · mount, two passes over (B, P).
        # Robot positions are clamped far enough inside the grid that every sensor lands on it.
        margin = self._mount_reach(mounts)
        base = np.empty(len(poses), dtype=np.complex64)
        base.real = np.clip((poses[:, 0] - s.x0_m) * self._inv_res + 0.5, margin, s.nx - 1 - margin)
        base.imag = np.clip((poses[:, 1] - s.y0_m) * self._inv_res + 0.5, margin, s.ny - 1 - margin)
        rot = np.empty(len(poses), dtype=np.complex64)
        rot.real = np.cos(th)
        rot.imag = np.sin(th)
        mount = ((mounts[:, 0] + 1j * mounts[:, 1]) * self._inv_res).astype(np.complex64)[:, None]
        grid = rot * mount
        grid += base
        # A multiple of 2π large enough to make every heading positive, so truncation is floor.
        gk = (mounts[:, 2] * self._theta_scale + (0.5 + 64 * s.n_theta)).astype(np.float32)[:, None] + th * (
            np.float32(self._theta_scale)
        )
        k = gk.astype(np.int32)
        if self._theta_mask:
            np.bitwise_and(k, self._theta_mask, out=k)
        else:
            np.remainder(k, s.n_theta, out=k)
        idx = grid.real.astype(np.int32)
        idx *= s.ny
        idx += grid.imag.astype(np.int32)
        idx *= s.n_theta
        idx += k
        return np.take(self._flat, idx).T

    def _mount_reach(self, mounts: np.ndarray) -> float:
        """Grid cells between the robot centre and its farthest sensor, plus one."""
        return float(np.max(np.hypot(mounts[:, 0], mounts[:, 1]), initial=0.0)) * self._inv_res + 1.0
