"""One camera's table: the bucket grid, a bounded reservoir of raw samples, the fitted model, the choice.

`refit` is the method's learning step:
1. estimate the near-edge direction n̂ from a fit of (pixel → robot pose moved to the near edge with the
   previous n̂; three rounds from n̂ = 0 the first time);
2. move every sample to its near edge: ground = centre + near_edge_offset(footprint, heading, n̂(pixel));
3. hold out every fifth sample (by id), fit both tables on the rest, and measure both on the held-out ones;
4. pick the default method by held-out median error; refit the fitted table on everything.
When n̂ turned by more than `rebuild_angle_rad` the caller rebuilds the bucket grid from the sample file.

Memory is fixed per camera: the bucket grid (44 B per bucket), the reservoir (`reservoir_max` samples,
56 B each) and the fitted grids (< 1 MB). The raw samples beyond the reservoir stay on disk only.
One camera's table read top to bottom: samples, learning, lookups, coverage.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from services.mapstore.buckets import BucketGrid
from services.mapstore.direction import DirectionField, Footprint, near_edge_offset, near_edge_offsets
from services.mapstore.error_estimate import ErrorConfig, ErrorEstimate
from services.mapstore.fitted import FitConfig, FittedModel, fit_model, sigma_grid

METHODS = ("buckets", "fitted")


@dataclass(frozen=True)
class TableConfig:
    """Per-camera table settings."""

    bucket_px: int = 1
    bucket_radius_px: float = 20.0  # the published method's averaging radius
    reservoir_max: int = 20_000
    refit_growth: float = 0.1  # refit when samples grew by this fraction since the last fit …
    refit_min_new: int = 25  # … and at least this many are new …
    refit_max_new: int = 5_000  # … or when this many are new, whatever the growth …
    refit_novel: int = 25  # … or when this many new ones fall outside the covered area (the table grows)
    fit: FitConfig = FitConfig()
    coverage_cell_px: int = 20
    coverage_sigma_bad_m: float = 0.15  # quality 0 at this 1-sigma error
    rebuild_angle_rad: float = 0.02  # rebuild the buckets when n̂ turned by more than this anywhere
    gate_m: float = (
        0.35  # a new sample farther than max(this, gate_sigmas · σ) from the checked fitted table …
    )
    gate_sigmas: float = 4.0  # … is a wrong blob (a person taken for the robot) and is not stored
    gate_max_held_out_m: float = (
        0.08  # the gate works only while the table's held-out median error is below this
    )
    gate_window: int = 100  # … and stands aside while more than half of the last this many checks failed
    seen_cell_m: float = 0.25  # where the camera saw the robot's centre, on a ground grid of this cell …
    seen_radius_m: float = 0.75  # … is "seen" within this distance (the view reaches there)
    seen_near_n: int = 8  # a learnable answer names where the robot was seen at this many nearest pixels
    error: ErrorConfig = ErrorConfig()  # the table's own error estimate from fresh sightings
    distrust_m: float | None = None  # where that estimate exceeds this, no answer is firm; None: never


class Answer(NamedTuple):
    """A lookup's result; `known` False means outside what the table covers (point is None)."""

    known: bool
    point: tuple[float, float] | None
    uncertainty: float | None
    method: str
    reason: str = ""
    provisional: bool = False  # with known False: `point` is an extrapolation beyond the covered area
    learnable: bool = False  # with known False: seeing the robot there may teach it (not a bad query)


def _mix64(x: int) -> int:
    """splitmix64: a deterministic hash of a sample id (reservoir slots, held-out split)."""
    x = (x + 0x9E3779B97F4A7C15) & 0xFFFFFFFFFFFFFFFF
    x = ((x ^ (x >> 30)) * 0xBF58476D1CE4E5B9) & 0xFFFFFFFFFFFFFFFF
    x = ((x ^ (x >> 27)) * 0x94D049BB133111EB) & 0xFFFFFFFFFFFFFFFF
    return x ^ (x >> 31)


class CameraTable:
    """A camera's pixel ↔ ground table."""

    def __init__(self, cam_id: str, width: int, height: int, cfg: TableConfig = TableConfig()) -> None:
        self.cam_id, self.width, self.height, self.cfg = cam_id, width, height, cfg
        self.buckets = BucketGrid(width, height, cfg.bucket_px, cfg.bucket_radius_px)
        self.direction = DirectionField(width, height)
        k = cfg.reservoir_max
        self._res = np.zeros((k, 6))  # u, v, centre x, centre y, heading, footprint index
        self.footprints: list[Footprint] = []
        self._res_id = np.zeros(k, dtype=np.int64)
        self._res_n = 0
        self.samples = 0
        self.fitted: FittedModel | None = None
        self.bucket_sigma: np.ndarray | None = None
        self.default_method = "buckets"
        self.heldout: dict[str, float | int | str] = {}
        self._fit_at = 0
        self._gate_log: deque[bool] = deque(maxlen=cfg.gate_window)  # recent checks: True = rejected
        self._novel = 0  # samples since the last fit outside the fitted table's covered area
        # Ground cells (seen_cell_m) the robot's centre was seen in.
        self._seen_cells: set[tuple[int, int]] = set()
        self.error = ErrorEstimate(width, height, cfg.error)

    # ------------------------------------------------------------------------------------ samples
    def _fp_index(self, fp: Footprint) -> int:
        try:
            return self.footprints.index(fp)
        except ValueError:
            self.footprints.append(fp)
            return len(self.footprints) - 1

    def shift(
        self, u: float, v: float, centre_x: float, centre_y: float, theta_rad: float, fp: Footprint
    ) -> tuple[float, float]:
        """The ground point the contact pixel sees: the footprint's near edge (the centre before n̂ is known)."""
        n, row_m = self.direction.at(u, v)
        ox, oy = near_edge_offset(fp, theta_rad, n, row_m)
        return centre_x + ox, centre_y + oy

    def grounds(self, uv: np.ndarray, pose: np.ndarray, fp_idx: np.ndarray) -> np.ndarray:
        """Near-edge ground points (N x 2) of N samples: pixels, poses (x, y, theta), footprint indices."""
        n, row_m = self.direction.at_many(uv)
        out = pose[:, :2].copy()
        for i, fp in enumerate(self.footprints):
            sel = fp_idx == i
            if sel.any():
                out[sel] += near_edge_offsets(fp, pose[sel, 2], n[sel], row_m[sel])
        return out

    def add(
        self,
        sample_id: int,
        u: float,
        v: float,
        pose: tuple[float, float, float],
        fp: Footprint,
        ground: tuple[float, float] | None = None,
    ) -> None:
        """Add one stored sample (pixel, robot pose x, y, theta): to its bucket and to the fitting reservoir.

        `ground` is the near-edge point when the caller computed it already. The reservoir is Algorithm R with
        the slot drawn from a hash of the sample id, so a reload rebuilds the same set.
        """
        gx, gy = ground if ground is not None else self.shift(u, v, pose[0], pose[1], pose[2], fp)
        self.buckets.add(u, v, gx, gy)
        self.samples += 1
        c = self.cfg.seen_cell_m
        self._seen_cells.add((math.floor(pose[0] / c), math.floor(pose[1] / c)))
        if self.fitted is not None and not self.fitted.answerable(u, v):
            self._novel += 1
        row = (u, v, pose[0], pose[1], pose[2], self._fp_index(fp))
        if self._res_n < self.cfg.reservoir_max:
            self._res[self._res_n] = row
            self._res_id[self._res_n] = sample_id
            self._res_n += 1
        else:
            j = _mix64(sample_id) % self.samples
            if j < self.cfg.reservoir_max:
                self._res[j] = row
                self._res_id[j] = sample_id

    def rebuild_buckets(self, chunks: Iterable, footprint_of: Callable[[str], Footprint]) -> None:
        """Refill the bucket grid from the sample file with the current n̂ (chunks from `iter_chunks`)."""
        self.buckets.clear()
        for _cams, robots, arr in chunks:
            fp_idx = np.array([self._fp_index(footprint_of(r)) for r in robots])
            self.buckets.add_many(arr[:, 1:3], self.grounds(arr[:, 1:3], arr[:, 3:6], fp_idx))

    def reservoir(self) -> tuple[np.ndarray, np.ndarray]:
        """The fitting set: (N x 6 of u, v, centre x, centre y, heading, footprint index; N ids)."""
        return self._res[: self._res_n], self._res_id[: self._res_n]

    def refit_due(self) -> bool:
        """Whether enough new samples arrived since the last fit."""
        new = self.samples - self._fit_at
        if self.samples < self.cfg.fit.min_samples or new <= 0:
            return False
        if self._fit_at == 0:
            return True
        return (
            new >= self.cfg.refit_max_new
            or self._novel >= self.cfg.refit_novel
            or (new >= self.cfg.refit_min_new and new >= self.cfg.refit_growth * self._fit_at)
        )

    def note_residual(self, u: float, v: float, ground: tuple[float, float]) -> None:
        """Before a new sample is added: how far the table's answer at its pixel lies from its ground point
        (a held-out residual for the error estimate; nothing while the table cannot answer there)."""
        a = self._pixel_to_ground(u, v)  # the table's own answer, trusted or not
        if a.known and a.point is not None:
            self.error.note(u, v, math.hypot(a.point[0] - ground[0], a.point[1] - ground[1]))

    def coverage_errors(self) -> tuple[float | None, ...]:
        """The error estimate of each coverage cell's region, row-major like `coverage_grid`."""
        k = self.cfg.coverage_cell_px
        cols, rows = (self.width + k - 1) // k, (self.height + k - 1) // k
        us = np.minimum((np.arange(cols) + 0.5) * k, self.width - 1)
        vs = np.minimum((np.arange(rows) + 0.5) * k, self.height - 1)
        uu, vv = np.meshgrid(us, vs)
        est = self.error.at_many(np.column_stack([uu.ravel(), vv.ravel()]))
        return tuple(None if not np.isfinite(e) else float(e) for e in est)

    def inconsistent(self, u: float, v: float, ground: tuple[float, float]) -> bool:
        """Whether a new sample (its pixel and near-edge ground point) contradicts the checked fitted table.

        Only a fitted table that is the default and whose held-out median error is small judges; inside its
        covered area the allowance is max(gate_m, gate_sigmas · σ), beyond it the provisional σ (which grows
        with the distance) counts. While more than half of the recent checks fail, the table is more likely
        wrong than the samples: the gate stands aside until the next refit.
        """
        f = self.fitted
        held_out = self.heldout.get("fitted_heldout_median_m")
        if (
            f is None
            or self.default_method != "fitted"
            or not isinstance(held_out, float)
            or held_out > self.cfg.gate_max_held_out_m
        ):
            return False
        r = f.pixel_to_ground(u, v)
        if r is None:
            e = f.extrapolate(u, v)
            if e is None:
                return False
            r = e[:3]
        allowed = max(self.cfg.gate_m, self.cfg.gate_sigmas * r[2])
        bad = math.hypot(r[0] - ground[0], r[1] - ground[1]) > allowed
        log = self._gate_log
        if len(log) == log.maxlen and sum(log) > len(log) // 2:
            return False
        log.append(bad)
        return bad

    # ------------------------------------------------------------------------------------ learning
    def refit(self) -> bool:
        """Re-learn n̂, both tables' held-out errors, the default method and the fitted table.

        Returns True when n̂ turned by more than `rebuild_angle_rad`: the bucket grid, filled with the old
        near-edge points, should be rebuilt from the sample file (`rebuild_buckets`).
        """
        data, ids = self.reservoir()
        self._fit_at = self.samples
        self._novel = 0
        self._gate_log.clear()
        self.error.reset()  # residuals against the old table say nothing of the new one
        if len(data) < self.cfg.fit.min_samples:
            return False
        uv, pose, fp_idx = data[:, :2], data[:, 2:5], data[:, 5].astype(np.int64)
        W, H, cfg = self.width, self.height, self.cfg
        turned = 0.0
        try:
            for _ in range(1 if self.direction.known else 3):
                ground = self.grounds(uv, pose, fp_idx)
                m = fit_model(uv, ground, W, H, cfg.fit, forward_only=True)
                turned = max(turned, self.direction.estimate(m.raw_many))
        except ValueError as e:
            self.heldout = {"error": str(e)}
            return False
        ground = self.grounds(uv, pose, fp_idx)

        test = np.array([_mix64(int(i)) % 5 == 0 for i in ids], dtype=bool)
        train = ~test
        stats: dict[str, float | int | str] = {"samples": int(self.samples), "fit_set": int(len(uv))}
        fitted_err = bucket_err = None
        if test.sum() >= 20 and train.sum() >= cfg.fit.min_samples:
            try:
                m_tr = fit_model(uv[train], ground[train], W, H, cfg.fit)
                g_f, _ = m_tr.pixel_to_ground_many(uv[test])
                fitted_err = np.hypot(*(g_f - ground[test]).T)
            except ValueError:
                fitted_err = None
            b_tr = BucketGrid.from_samples(
                W, H, uv[train], ground[train], cfg.bucket_px, cfg.bucket_radius_px
            )
            g_b, _ = b_tr.lookup_many(uv[test])
            bucket_err = np.hypot(*(g_b - ground[test]).T)
        try:
            self.fitted = fit_model(uv, ground, W, H, cfg.fit)
        except ValueError as e:
            self.fitted = None
            stats["fit_error"] = str(e)
        uv_te = uv[test]
        if bucket_err is not None:
            self.bucket_sigma = sigma_grid(uv_te, bucket_err, W, H, cfg.fit)
            stats.update(_summary("buckets", bucket_err))
        if fitted_err is not None and self.fitted is not None:
            self.fitted.sigma = sigma_grid(uv_te, fitted_err, W, H, cfg.fit)
            stats.update(_summary("fitted", fitted_err))
        self.default_method = _choose(fitted_err, bucket_err, self.fitted is not None)
        stats["default"] = self.default_method
        stats["direction_turned_rad"] = round(turned, 4)
        self.heldout = stats
        return turned > cfg.rebuild_angle_rad

    def seen_near(self, x: float, y: float) -> bool:
        """Whether the camera has seen a robot's centre within `seen_radius_m` of the ground point (x, y)."""
        if not (math.isfinite(x) and math.isfinite(y)) or not self._seen_cells:
            return False
        c, r = self.cfg.seen_cell_m, self.cfg.seen_radius_m
        n = int(math.ceil(r / c))
        i0, j0 = math.floor(x / c), math.floor(y / c)
        for i in range(i0 - n, i0 + n + 1):
            for j in range(j0 - n, j0 + n + 1):
                if (i, j) in self._seen_cells and math.hypot((i + 0.5) * c - x, (j + 0.5) * c - y) <= r:
                    return True
        return False

    def seen_near_pixel(self, u: float, v: float) -> tuple[tuple[float, float], ...]:
        """Where the robot's centre was (ground, metres) in the fitting set's samples nearest to pixel (u, v),
        nearest first: the known floor closest, in this camera's image, to what the pixel sees."""
        data, _ = self.reservoir()
        if not len(data) or not (math.isfinite(u) and math.isfinite(v)):
            return ()
        d = np.hypot(data[:, 0] - u, data[:, 1] - v)
        k = min(self.cfg.seen_near_n, len(d))
        idx = np.argpartition(d, k - 1)[:k]
        idx = idx[np.argsort(d[idx], kind="stable")]
        return tuple((float(data[i, 2]), float(data[i, 3])) for i in idx)

    # ------------------------------------------------------------------------------------ lookups
    def _method(self, method: str) -> str:
        return self.default_method if method == "default" else method

    def distrusted(self, u: float, v: float) -> float | None:
        """The error estimate at pixel (u, v) when it exceeds `distrust_m` (fresh sightings contradict the
        table there), else None."""
        if self.cfg.distrust_m is None:
            return None
        e = self.error.at(u, v)
        return e if e is not None and e > self.cfg.distrust_m else None

    def pixel_to_ground(self, u: float, v: float, method: str = "default") -> Answer:
        """Pixel → ground (metres) with a 1-sigma uncertainty (metres); unknown outside the covered area, and
        provisional at most where the table distrusts itself (its error estimate there is the uncertainty)."""
        a = self._pixel_to_ground(u, v, method)
        e = self.distrusted(u, v) if a.point is not None else None
        if e is None:
            return a
        why = f"the table distrusts this region: fresh sightings lie {e:.2f} m from its answers"
        return Answer(
            False, a.point, max(e, a.uncertainty or 0.0), a.method, why, provisional=True, learnable=True
        )

    def _pixel_to_ground(self, u: float, v: float, method: str = "default") -> Answer:
        m = self._method(method)
        if not (math.isfinite(u) and math.isfinite(v)):
            return Answer(False, None, None, m, "non-finite pixel")
        if not (0 <= u <= self.width - 1 and 0 <= v <= self.height - 1):
            return Answer(False, None, None, m, "pixel outside the image")
        if not self.direction.known:
            why = f"table not learned yet ({self.samples} samples)"
            return Answer(False, None, None, m, why, learnable=True)
        if m == "fitted":
            if self.fitted is None:
                return Answer(False, None, None, m, "no fitted table", learnable=True)
            r = self.fitted.pixel_to_ground(u, v)
            if r is None:
                e = self.fitted.extrapolate(u, v)
                if e is None:
                    return Answer(False, None, None, m, "outside the covered area", learnable=True)
                why = f"outside the covered area (provisional: extrapolated {e[3]:.0f} px beyond it)"
                return Answer(False, (e[0], e[1]), e[2], m, why, provisional=True, learnable=True)
            return Answer(True, (r[0], r[1]), r[2], m)
        if m == "buckets":
            b = self.buckets.lookup(u, v)
            if b is None:
                why = f"no bucket within {self.cfg.bucket_radius_px:g} px"
                return Answer(False, None, None, m, why, learnable=True)
            return Answer(True, (b[0], b[1]), self._bucket_sigma(u, v), m)
        return Answer(False, None, None, m, f"unknown method {method!r}")

    def pixel_to_ground_cov(
        self, u: float, v: float, pixel_sigma: float = 1.0
    ) -> tuple[Answer, np.ndarray | None]:
        """The default answer plus its 2 x 2 ground covariance (m²) for a target pixel known to ±pixel_sigma.

        Σ = J · pixel_sigma² · Jᵀ + (σ_table² / 2) · I, with J = d(ground)/d(pixel) from the fitted model, so
        that a camera's long depth axis counts for less. None when the table has no fitted model.
        """
        a = self.pixel_to_ground(u, v)
        if not a.known or self.fitted is None:
            return a, None
        p = np.array([[u + 1, v], [u - 1, v], [u, v + 1], [u, v - 1]], dtype=float)
        g = self.fitted.raw_many(p)
        jac = np.column_stack([(g[0] - g[1]) / 2, (g[2] - g[3]) / 2])
        sigma = float(a.uncertainty or 0.0)
        return a, pixel_sigma**2 * jac @ jac.T + (sigma**2 / 2) * np.eye(2)

    def _bucket_sigma(self, u: float, v: float) -> float:
        s = self.bucket_sigma
        if s is None:
            return self.cfg.fit.inlier_floor_m
        k = self.cfg.fit.sigma_cell_px
        return float(s[min(int(v) // k, s.shape[0] - 1), min(int(u) // k, s.shape[1] - 1)])

    def pixel_to_ground_many(self, uv: np.ndarray, method: str = "default") -> tuple[np.ndarray, np.ndarray]:
        """N pixels → (N x 2 ground, NaN where unknown; N sigmas)."""
        m = self._method(method)
        if not self.direction.known or (m == "fitted" and self.fitted is None):
            return np.full((len(uv), 2), np.nan), np.full(len(uv), np.nan)
        if m == "fitted":
            return self.fitted.pixel_to_ground_many(uv)
        g, n = self.buckets.lookup_many(uv)
        s = np.array([self._bucket_sigma(float(a), float(b)) for a, b in uv]) if len(uv) else np.zeros(0)
        return g, np.where(n > 0, s, np.nan)

    def ground_to_pixel(self, x: float, y: float, method: str = "default") -> Answer:
        """Ground (metres) → the pixel where the robot's contact point would appear, 1-sigma in pixels."""
        m = self._method(method)
        if not (math.isfinite(x) and math.isfinite(y)):
            return Answer(False, None, None, m, "non-finite ground point")
        if not self.direction.known:
            return Answer(False, None, None, m, f"table not learned yet ({self.samples} samples)")
        if m == "fitted":
            if self.fitted is None:
                return Answer(False, None, None, m, "no fitted table")
            r = self.fitted.ground_to_pixel(x, y)
        elif m == "buckets":
            b = self.buckets.ground_to_pixel(x, y)
            r = None if b is None else (b[0], b[1], self.cfg.bucket_radius_px / 2)
        else:
            return Answer(False, None, None, m, f"unknown method {method!r}")
        if r is None:
            return Answer(False, None, None, m, "outside the covered area")
        e = self.distrusted(r[0], r[1])
        if e is not None:
            return Answer(False, None, None, m, f"the table distrusts this region ({e:.2f} m off)")
        return Answer(True, (r[0], r[1]), r[2], m)

    def robot_to_pixel(
        self, x: float, y: float, theta_rad: float, fp: Footprint, method: str = "default"
    ) -> Answer:
        """Where a robot with its centre at (x, y) and this heading appears: its ground-contact pixel.

        The near edge depends on n̂ at the pixel being sought: two rounds from the centre's pixel suffice.
        """
        if not all(math.isfinite(a) for a in (x, y, theta_rad)):
            return Answer(False, None, None, self._method(method), "non-finite robot pose")
        if not self.direction.known or self.fitted is None:
            return self.ground_to_pixel(x, y, method)
        gx, gy = x, y
        for _ in range(2):
            u, v = self.fitted.raw_inverse_many(np.array([[gx, gy]]))[0].tolist()
            if not (math.isfinite(u) and math.isfinite(v)):
                break
            gx, gy = self.shift(u, v, x, y, theta_rad, fp)
        return self.ground_to_pixel(gx, gy, method)

    # ------------------------------------------------------------------------------------ coverage
    def coverage_grid(self) -> tuple[int, int, np.ndarray]:
        """(cols, rows, quality row-major) on the coarse cell grid, for the default method."""
        k = self.cfg.coverage_cell_px
        cols, rows = (self.width + k - 1) // k, (self.height + k - 1) // k
        us = np.minimum((np.arange(cols) + 0.5) * k, self.width - 1)
        vs = np.minimum((np.arange(rows) + 0.5) * k, self.height - 1)
        uu, vv = np.meshgrid(us, vs)
        g, s = self.pixel_to_ground_many(np.column_stack([uu.ravel(), vv.ravel()]))
        known = np.isfinite(g).all(axis=1)
        q = np.zeros(len(g))
        q[known] = np.clip(1.0 - s[known] / self.cfg.coverage_sigma_bad_m, 0.05, 1.0)
        if self.cfg.distrust_m is not None:
            est = self.error.at_many(np.column_stack([uu.ravel(), vv.ravel()]))
            q[est > self.cfg.distrust_m] = 0.0
        return cols, rows, q

    def memory_bytes(self) -> int:
        """Bytes held by this table's arrays (fixed by image size and `reservoir_max`)."""
        n = self.buckets.memory_bytes() + self._res.nbytes + self._res_id.nbytes + self.direction.n.nbytes
        n += self.error.memory_bytes()
        if self.fitted is not None:
            f = self.fitted
            for grid in (f.forward_res, f.inverse_res):
                if grid is not None:
                    n += grid.values.nbytes
            n += f.mask.nbytes + f.sigma.nbytes
        return n


def _summary(name: str, err: np.ndarray) -> dict[str, float | int]:
    ok = np.isfinite(err)
    if not ok.any():
        return {f"{name}_heldout_answered": 0}
    return {
        f"{name}_heldout_median_m": float(np.median(err[ok])),
        f"{name}_heldout_p95_m": float(np.percentile(err[ok], 95)),
        f"{name}_heldout_answered": float(ok.mean()),
    }


def _choose(fitted_err: np.ndarray | None, bucket_err: np.ndarray | None, have_fitted: bool) -> str:
    """The default method: lower held-out median error on the held-out samples both answered; the published
    buckets (local averages, no extrapolation) until the fitted table has been checked on held-out samples."""
    if not have_fitted or fitted_err is None or bucket_err is None:
        return "buckets"
    both = np.isfinite(fitted_err) & np.isfinite(bucket_err)
    if both.sum() < 10:
        return "buckets"
    return "fitted" if np.median(fitted_err[both]) <= np.median(bucket_err[both]) else "buckets"
