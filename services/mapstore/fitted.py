"""The fitted table: a robust homography plus a smooth residual correction, pixel ↔ ground.

Steps (named after the method):
1. `fit_homography` — cv2.findHomography pixel → ground with RANSAC (threshold in the destination's units,
   metres) or LMEDS; rejects wrong blobs.
2. `fit_residual` — a thin-plate spline (scipy RBFInterpolator, strong smoothing) of what the homography
   leaves, fitted to per-cell means of the inliers' residuals; it absorbs lens distortion and uneven floors.
   Re-trimming of inliers against the full model, then a final spline.
3. `coverage_mask` — the answerable region: inside the convex hull of the inlier pixels plus a margin AND
   enough inlier samples nearby. Elsewhere the answer is unknown.
4. The same for ground → pixel, with the inverse homography and a spline of the pixel residuals.
5. `extrapolate` — beyond the covered region, within `extrapolate_max_px` of it and well short of the
   horizon, the model's extrapolation as a *provisional* point whose 1-sigma grows with the distance from
   the covered region (`extrapolate_sigma_frac` of it, in metres): enough to drive towards while the table
   fills, never a known answer.

The spline is sampled once onto a grid (every `grid_px` pixels / `grid_m` metres) and read back bilinearly, so
a lookup is a few dozen float operations.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np
from scipy.interpolate import RBFInterpolator


@dataclass(frozen=True)
class FitConfig:
    """How the fitted table is built."""

    robust_method: str = "RANSAC"  # or "LMEDS"
    ransac_thresh_m: float = 0.25  # findHomography's threshold is in destination units: metres here
    spline_cell_px: int = 24  # residuals are averaged per cell before the spline
    spline_smoothing: float = 1e-2  # per cell, divided by the cell's sample count
    grid_px: int = 8  # the spline is sampled on this pixel grid
    inlier_sigmas: float = 4.0  # final inliers: |residual| < max(k · robust sigma, floor)
    inlier_floor_m: float = 0.08
    mask_cell_px: int = 8
    hull_margin_px: int = 16
    density_radius_px: int = 32
    density_min: int = 3  # inlier samples within density_radius_px for a pixel to be answerable
    sigma_cell_px: int = 32
    min_samples: int = 30
    min_spread_m: float = 0.3  # the floor the samples cover must span this much across (1-sigma, minor axis,
    spread_cell_m: float = 0.25  # over the centres of the ground cells of this size holding at least
    spread_cell_min: int = 2  # this many samples: where the robot was seen, not how often)
    extrapolate_max_px: float = 320.0  # provisional answers no farther than this from the covered region
    extrapolate_sigma_frac: float = 0.15  # their 1-sigma grows by this fraction of that distance (metres)
    extrapolate_w_frac: float = 0.5  # and their homography scale w stays above this share of the samples'


def ground_spread_m(ground: np.ndarray, cell_m: float, min_count: int) -> float:
    """How far across (metres, 1-sigma of the minor axis) the floor under N ground points spans, counted over
    the centres of the `cell_m` cells holding at least `min_count` of them: 500 sightings along a corridor's
    middle and 60 on each side of it span what the three strips span, not what the crowded middle makes of
    the mean; a lone wrong blob far off counts for nothing."""
    cells, counts = np.unique(np.floor(ground / cell_m).astype(np.int64), axis=0, return_counts=True)
    centres = (cells[counts >= min_count] + 0.5) * cell_m
    if len(centres) < 3:
        return 0.0
    return float(np.sqrt(max(np.linalg.eigvalsh(np.cov(centres.T))[0], 0.0)))


def _apply_h(h: np.ndarray, p: np.ndarray) -> np.ndarray:
    q = p @ h[:, :2].T + h[:, 2]
    return q[:, :2] / q[:, 2:3]


def fit_homography(uv: np.ndarray, ground: np.ndarray, cfg: FitConfig) -> tuple[np.ndarray, np.ndarray]:
    """Robust homography pixel → ground; returns (H 3x3, inlier mask)."""
    method = cv2.LMEDS if cfg.robust_method.upper() == "LMEDS" else cv2.RANSAC
    h, mask = cv2.findHomography(
        uv.astype(np.float64), ground.astype(np.float64), method, cfg.ransac_thresh_m, maxIters=4000
    )
    if h is None:
        raise ValueError("findHomography found no model (degenerate samples: a line, or too few)")
    return h, mask.ravel().astype(bool)


class _Grid2:
    """A 2-vector field sampled on a regular grid, read bilinearly (clamped at the edges)."""

    def __init__(self, x0: float, y0: float, step: float, values: np.ndarray) -> None:
        self.x0, self.y0, self.step = x0, y0, step
        self.values = values  # (rows, cols, 2)
        self.rows, self.cols = values.shape[:2]
        self._flat: list[float] = (
            values.ravel().tolist()
        )  # Python floats: scalar reads without numpy overhead

    def at(self, x: float, y: float) -> tuple[float, float]:
        fx = min(max((x - self.x0) / self.step, 0.0), self.cols - 1.000001)
        fy = min(max((y - self.y0) / self.step, 0.0), self.rows - 1.000001)
        c, r = int(fx), int(fy)
        ax, ay = fx - c, fy - r
        f, i, j = self._flat, 2 * (r * self.cols + c), 2 * ((r + 1) * self.cols + c)
        w00, w01, w10, w11 = (1 - ax) * (1 - ay), ax * (1 - ay), (1 - ax) * ay, ax * ay
        return (
            w00 * f[i] + w01 * f[i + 2] + w10 * f[j] + w11 * f[j + 2],
            w00 * f[i + 1] + w01 * f[i + 3] + w10 * f[j + 1] + w11 * f[j + 3],
        )

    def at_many(self, p: np.ndarray) -> np.ndarray:
        fx = np.clip((p[:, 0] - self.x0) / self.step, 0.0, self.cols - 1.000001)
        fy = np.clip((p[:, 1] - self.y0) / self.step, 0.0, self.rows - 1.000001)
        c, r = fx.astype(np.int64), fy.astype(np.int64)
        ax, ay = (fx - c)[:, None], (fy - r)[:, None]
        v = self.values
        return (
            (1 - ax) * (1 - ay) * v[r, c]
            + ax * (1 - ay) * v[r, c + 1]
            + (1 - ax) * ay * v[r + 1, c]
            + ax * ay * v[r + 1, c + 1]
        )


def _cell_means(keys: np.ndarray, *arrays: np.ndarray) -> tuple[np.ndarray, list[np.ndarray]]:
    """Group rows by integer key; returns (counts, per-array means)."""
    uniq, inv, counts = np.unique(keys, return_inverse=True, return_counts=True)
    out = []
    for a in arrays:
        s = np.zeros((len(uniq), a.shape[1]))
        np.add.at(s, inv, a)
        out.append(s / counts[:, None])
    return counts, out


def fit_residual(
    points: np.ndarray, residuals: np.ndarray, cell_keys: np.ndarray, scale: float, smoothing: float
) -> RBFInterpolator | None:
    """Thin-plate spline of residuals over (points / scale), fitted to per-cell means; None if too few cells."""
    counts, (pm, rm) = _cell_means(cell_keys, points, residuals)
    if len(counts) < 6:
        return None
    return RBFInterpolator(
        pm / scale, rm, kernel="thin_plate_spline", smoothing=smoothing / counts.astype(float), degree=1
    )


class FittedModel:
    """A fitted camera table. Build with `fit_model`; lookups are O(1)."""

    def __init__(self, width: int, height: int, cfg: FitConfig) -> None:
        self.width, self.height, self.cfg = width, height, cfg
        self.h = np.eye(3)
        self.h_inv = np.eye(3)
        self.forward_res: _Grid2 | None = None
        self.inverse_res: _Grid2 | None = None
        self._mask = np.zeros((1, 1), dtype=bool)
        self._sigma = np.zeros((1, 1))
        self._mask_rows: list[list[bool]] = [[False]]
        self._sigma_rows: list[list[float]] = [[0.0]]
        self.inliers = 0
        self.samples = 0
        self._hf: tuple[float, ...] = tuple(np.eye(3).ravel())
        self._gap_px = np.zeros((1, 1))  # per mask cell: distance (px) to the nearest covered cell
        self._w_sign = 1.0
        self._w_min = 0.0  # smallest |w| the provisional answers accept

    @property
    def mask(self) -> np.ndarray:
        """Answerable cells (`mask_cell_px` square), row-major."""
        return self._mask

    @mask.setter
    def mask(self, value: np.ndarray) -> None:
        self._mask = value
        self._mask_rows = value.tolist()

    @property
    def sigma(self) -> np.ndarray:
        """1-sigma error (metres) per `sigma_cell_px` cell."""
        return self._sigma

    @sigma.setter
    def sigma(self, value: np.ndarray) -> None:
        self._sigma = value
        self._sigma_rows = value.tolist()

    # ------------------------------------------------------------------------------------ raw model
    def raw_many(self, uv: np.ndarray) -> np.ndarray:
        """Model pixel → ground for N pixels, ignoring coverage (used for n̂ and evaluation)."""
        g = _apply_h(self.h, uv)
        if self.forward_res is not None:
            g = g + self.forward_res.at_many(uv)
        return g

    def raw_inverse_many(self, xy: np.ndarray) -> np.ndarray:
        """Model ground → pixel for N points, ignoring coverage."""
        p = _apply_h(self.h_inv, xy)
        if self.inverse_res is not None:
            p = p + self.inverse_res.at_many(xy)
        return p

    # ------------------------------------------------------------------------------------ coverage
    def answerable(self, u: float, v: float) -> bool:
        """Whether a pixel lies in the covered region."""
        if not (0 <= u < self.width and 0 <= v < self.height):
            return False
        k = self.cfg.mask_cell_px
        return self._mask_rows[int(v) // k][int(u) // k]

    def answerable_many(self, uv: np.ndarray) -> np.ndarray:
        inside = (uv[:, 0] >= 0) & (uv[:, 0] < self.width) & (uv[:, 1] >= 0) & (uv[:, 1] < self.height)
        k = self.cfg.mask_cell_px
        r = np.clip(uv[:, 1].astype(np.int64) // k, 0, self.mask.shape[0] - 1)
        c = np.clip(uv[:, 0].astype(np.int64) // k, 0, self.mask.shape[1] - 1)
        return inside & self.mask[r, c]

    def sigma_at(self, u: float, v: float) -> float:
        """1-sigma error (metres) expected at a pixel, from held-out residuals."""
        k = self.cfg.sigma_cell_px
        rows = self._sigma_rows
        r = min(max(int(v) // k, 0), len(rows) - 1)
        row = rows[r]
        return row[min(max(int(u) // k, 0), len(row) - 1)]

    def sigma_many(self, uv: np.ndarray) -> np.ndarray:
        k = self.cfg.sigma_cell_px
        r = np.clip(uv[:, 1].astype(np.int64) // k, 0, self.sigma.shape[0] - 1)
        c = np.clip(uv[:, 0].astype(np.int64) // k, 0, self.sigma.shape[1] - 1)
        return self.sigma[r, c]

    def set_extrapolation(self, uv: np.ndarray) -> None:
        """Prepare `extrapolate` from the mask and the inlier pixels (the homography's side of the horizon)."""
        k = self.cfg.mask_cell_px
        uncovered = (~self.mask).astype(np.uint8)
        if uncovered.all():
            self._gap_px = np.full(self.mask.shape, np.inf)
        else:
            self._gap_px = cv2.distanceTransform(uncovered, cv2.DIST_L2, 5).astype(float) * k
        w = uv @ self.h[2, :2] + self.h[2, 2]
        self._w_sign = 1.0 if float(np.median(w)) >= 0 else -1.0
        self._w_min = self.cfg.extrapolate_w_frac * float(np.min(np.abs(w))) if len(w) else math.inf

    def extrapolate(self, u: float, v: float) -> tuple[float, float, float, float] | None:
        """Pixel outside the covered region → (x m, y m, 1-sigma m, gap px) extrapolated by the model; None
        when the pixel is covered, too far from the covered region, or towards the horizon."""
        if self.answerable(u, v) or not (0 <= u < self.width and 0 <= v < self.height):
            return None
        k = self.cfg.mask_cell_px
        gap = float(
            self._gap_px[
                min(int(v) // k, self._gap_px.shape[0] - 1), min(int(u) // k, self._gap_px.shape[1] - 1)
            ]
        )
        if not gap <= self.cfg.extrapolate_max_px:
            return None
        h = self._hf
        w = h[6] * u + h[7] * v + h[8]
        if self._w_sign * w < self._w_min:
            return None
        g = self.raw_many(np.array([[u, v], [u + 1.0, v], [u, v + 1.0]]))
        d = g[1:] - g[0]
        m_per_px = math.sqrt(abs(d[0, 0] * d[1, 1] - d[0, 1] * d[1, 0]))
        sigma = self.sigma_at(u, v) + self.cfg.extrapolate_sigma_frac * gap * m_per_px
        return float(g[0, 0]), float(g[0, 1]), sigma, gap

    # ------------------------------------------------------------------------------------ lookups
    def pixel_to_ground(self, u: float, v: float) -> tuple[float, float, float] | None:
        """Pixel → (x m, y m, 1-sigma m), or None outside the covered region."""
        if not self.answerable(u, v):
            return None
        h = self._hf
        w = h[6] * u + h[7] * v + h[8]
        x = (h[0] * u + h[1] * v + h[2]) / w
        y = (h[3] * u + h[4] * v + h[5]) / w
        if self.forward_res is not None:
            dx, dy = self.forward_res.at(u, v)
            x, y = x + dx, y + dy
        return x, y, self.sigma_at(u, v)

    def pixel_to_ground_many(self, uv: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """N pixels → (N x 2 ground, NaN where unknown; N sigmas)."""
        g = self.raw_many(uv)
        known = self.answerable_many(uv)
        g[~known] = np.nan
        s = np.where(known, self.sigma_many(uv), np.nan)
        return g, s

    def ground_to_pixel(self, x: float, y: float) -> tuple[float, float, float] | None:
        """Ground → (u, v, 1-sigma px) where the robot's contact point would appear; None if not covered."""
        p = self.raw_inverse_many(np.array([[x, y]]))[0]
        u, v = float(p[0]), float(p[1])
        if not self.answerable(u, v):
            return None
        # Round trip: the forward model must bring the pixel back near the asked point.
        g = self.raw_many(p[None, :])[0]
        sigma_m = self.sigma_at(u, v)
        if float(np.hypot(g[0] - x, g[1] - y)) > max(3 * sigma_m, 0.05):
            return None
        eps = 1.0
        gu = self.raw_many(np.array([[u + eps, v], [u, v + eps]])) - g
        m_per_px = float(np.sqrt(abs(gu[0, 0] * gu[1, 1] - gu[0, 1] * gu[1, 0]))) / eps
        return u, v, sigma_m / max(m_per_px, 1e-6)


def fit_model(
    uv: np.ndarray,
    ground: np.ndarray,
    width: int,
    height: int,
    cfg: FitConfig = FitConfig(),
    forward_only: bool = False,
) -> FittedModel:
    """Fit a camera table from N pixel ↔ ground pairs.

    The uncertainty grid starts from in-sample residuals (inflated); callers with held-out errors replace it
    with `sigma_grid`. `forward_only` skips the inverse, coverage and uncertainty (for intermediate fits).
    Raises ValueError when the samples cannot support a model.
    """
    if len(uv) < max(cfg.min_samples, 8):
        raise ValueError(f"{len(uv)} samples; the fitted table needs at least {cfg.min_samples}")
    spread_m = ground_spread_m(ground, cfg.spread_cell_m, cfg.spread_cell_min)
    if spread_m < cfg.min_spread_m:
        # A robot that drove one straight line: the homography is free across it, answers would be guesses.
        raise ValueError(f"samples span only {spread_m:.2f} m across (a line); need {cfg.min_spread_m:g} m")
    m = FittedModel(width, height, cfg)
    m.samples = len(uv)
    h, inl = fit_homography(uv, ground, cfg)
    m.h = h
    scale = float(max(width, height))
    cell_keys = (uv[:, 1].astype(np.int64) // cfg.spline_cell_px) * 100_000 + (
        uv[:, 0].astype(np.int64) // cfg.spline_cell_px
    )
    grid_u = np.arange(0, width + cfg.grid_px, cfg.grid_px, dtype=float)
    grid_v = np.arange(0, height + cfg.grid_px, cfg.grid_px, dtype=float)
    gu, gv = np.meshgrid(grid_u, grid_v)
    nodes = np.column_stack([gu.ravel(), gv.ravel()])

    def spline_forward(sel: np.ndarray) -> None:
        res = ground[sel] - _apply_h(m.h, uv[sel])
        rbf = fit_residual(uv[sel], res, cell_keys[sel], scale, cfg.spline_smoothing)
        m.forward_res = (
            None
            if rbf is None
            else _Grid2(0.0, 0.0, float(cfg.grid_px), rbf(nodes / scale).reshape(*gu.shape, 2))
        )

    spline_forward(inl)
    err = np.hypot(*(m.raw_many(uv) - ground).T)
    robust_sigma = 1.4826 * float(np.median(err[inl])) if inl.any() else cfg.inlier_floor_m
    inl = err < max(cfg.inlier_sigmas * robust_sigma, cfg.inlier_floor_m)
    if inl.sum() < 8:
        raise ValueError("too few inliers for the fitted table")
    # Refit the homography on the trimmed inliers (least squares), then the final spline.
    h2, _ = cv2.findHomography(uv[inl], ground[inl], 0)
    if h2 is not None:
        m.h = h2
    spline_forward(inl)
    m.h_inv = np.linalg.inv(m.h)
    m._hf = tuple(float(a) for a in m.h.ravel())
    m.inliers = int(inl.sum())
    if forward_only:
        return m

    # Inverse: ground → pixel.
    g_in, p_in = ground[inl], uv[inl]
    pres = p_in - _apply_h(m.h_inv, g_in)
    lo = g_in.min(axis=0)
    hi = g_in.max(axis=0)
    span = float(max(hi[0] - lo[0], hi[1] - lo[1], 0.1))
    step = span / 100.0
    lo = lo - 10 * step
    hi = hi + 10 * step
    rbf = fit_residual(g_in, pres, cell_keys[inl], span, cfg.spline_smoothing)
    if rbf is not None:
        xs = np.arange(lo[0], hi[0] + step, step)
        ys = np.arange(lo[1], hi[1] + step, step)
        gx, gy = np.meshgrid(xs, ys)
        vals = rbf(np.column_stack([gx.ravel(), gy.ravel()]) / span).reshape(*gx.shape, 2)
        m.inverse_res = _Grid2(float(lo[0]), float(lo[1]), step, vals)

    m.mask = coverage_mask(p_in, width, height, cfg)
    m.set_extrapolation(p_in)
    err_in = np.hypot(*(m.raw_many(uv[inl]) - ground[inl]).T)
    m.sigma = sigma_grid(uv[inl], 1.5 * err_in, width, height, cfg)
    return m


def coverage_mask(uv: np.ndarray, width: int, height: int, cfg: FitConfig) -> np.ndarray:
    """Answerable cells: inside the inliers' convex hull plus a margin, with enough inliers nearby."""
    k = cfg.mask_cell_px
    rows, cols = (height + k - 1) // k, (width + k - 1) // k
    hull = np.zeros((rows, cols), dtype=np.uint8)
    pts = cv2.convexHull((uv / k).astype(np.float32)).reshape(-1, 2)
    cv2.fillConvexPoly(hull, np.rint(pts).astype(np.int32), 1)
    m = max(1, int(round(cfg.hull_margin_px / k)))
    hull = cv2.dilate(hull, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * m + 1, 2 * m + 1)))
    hist = np.zeros((rows, cols), dtype=np.float32)
    np.add.at(
        hist,
        (np.clip(uv[:, 1].astype(int) // k, 0, rows - 1), np.clip(uv[:, 0].astype(int) // k, 0, cols - 1)),
        1,
    )
    rd = max(1, int(round(cfg.density_radius_px / k)))
    disc = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * rd + 1, 2 * rd + 1)).astype(np.float32)
    density = cv2.filter2D(hist, -1, disc, borderType=cv2.BORDER_CONSTANT)
    return (hull > 0) & (density >= cfg.density_min - 0.5)


def sigma_grid(uv: np.ndarray, err_m: np.ndarray, width: int, height: int, cfg: FitConfig) -> np.ndarray:
    """Per-cell 1-sigma error (metres) from errors at pixels, shrunk towards the camera-wide value.

    Gross errors (wrong blobs among the samples compared with) say nothing about a table's error: they are
    trimmed at max(k · robust sigma, floor) first.
    """
    k = cfg.sigma_cell_px
    rows, cols = (height + k - 1) // k, (width + k - 1) // k
    ok = np.isfinite(err_m)
    uv, err = uv[ok], err_m[ok]
    if len(err) == 0:
        return np.full((rows, cols), cfg.inlier_floor_m)
    robust = 1.4826 * float(np.median(err))
    keep = err < max(cfg.inlier_sigmas * robust, cfg.inlier_floor_m)
    uv, err = uv[keep], err[keep]
    glob = float(np.mean(err**2)) if len(err) else cfg.inlier_floor_m**2
    r = np.clip(uv[:, 1].astype(int) // k, 0, rows - 1)
    c = np.clip(uv[:, 0].astype(int) // k, 0, cols - 1)
    s = np.zeros((rows, cols))
    n = np.zeros((rows, cols))
    np.add.at(s, (r, c), err**2)
    np.add.at(n, (r, c), 1)
    prior = 5.0
    return np.sqrt((s + prior * glob) / (n + prior))
