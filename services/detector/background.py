"""The W4 background model (Haritaoglu, Harwood & Davis), with the fixes a real camera needs.

Training (`learn`, then `train`): over an empty-scene period, per pixel and colour channel,
  lambda(x) = temporal median, and among only the frames whose value is near the median
  (|I - lambda| <= max(2 sigma, floor), sigma from the median absolute deviation -- W4's "stationary" pixels,
  which keeps cars and people passing through out of the model):
  N(x) = minimum, M(x) = maximum, D(x) = largest inter-frame difference (both frames stationary).
  D gets a floor: compressed video repeats pixels exactly, so D = 0 for most of them.
Foreground (`classify`), W4's test with k = 4:  I < N - kD  or  I > M + kD  in any channel.
Lighting:
  - normalize: each frame is scaled by one gain so its background pixels (those that were background in the
    previous frame, on a sparse grid) match the model's reference brightness -- removes global flicker/drift;
  - update: each frame, one band of rows of the reference lambda moves toward the normalized frame by
    alpha = (time since that band's last update) / update_tau_s, only where the pixel is background and not
    within 4 px of foreground;
  - absorb: a foreground pixel that stays unchanged for absorb_s (an object put down, a chair moved, the
    ghost of something present while training) is taken into the background -- except inside the robot's
    blob, which the core protects; a blob the core finds to be a ghost (`ghosts.py`) at once.
    N and M are kept as fixed offsets below/above lambda, so the whole learned range follows slow change.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np


@dataclass(frozen=True)
class W4Params:
    """Background model parameters (grey levels are 0..255)."""

    k: float = 4.0
    d_floor: float = 4.0
    """minimum D(x), grey levels"""
    train_s: float = 60.0
    """length of the empty-scene period, seconds of frame stamps"""
    train_max_samples: int = 48
    """frame pairs kept for training (evenly spread over train_s); bounds memory"""
    stationary_sigmas: float = 2.0
    stationary_floor: float = 10.0
    """a sample is 'near the median' if within max(stationary_sigmas * sigma, stationary_floor) levels"""
    normalize: bool = True
    gain_grid_px: int = 8
    """the gain is estimated on every n-th pixel in both directions"""
    update_tau_s: float = 30.0
    update_bands: int = 32
    absorb_s: float = 60.0
    """a foreground pixel that has not changed for this long becomes background (0 disables)"""
    absorb_steady_levels: float = 12.0
    """the update touches one of this many horizontal bands per frame"""
    shadow_suppression: bool = True
    shadow_ratio: tuple[float, float] = (0.4, 0.8)
    """a foreground pixel whose every channel is this fraction of the background reference is a shadow"""


def _kth_smallest(frames: list[np.ndarray], k: int) -> np.ndarray:
    """Per element, the k-th smallest (0-based) value over uint8 frames: the largest v with
    #{frames < v} <= k, found bit by bit from the top."""
    shape = frames[0].shape
    flat = [f.reshape(shape[0], -1) for f in frames]  # single channel, so compare() yields a usable mask
    cand = np.zeros_like(flat[0])
    count = np.empty_like(flat[0])
    for bit in range(7, -1, -1):
        trial = cv2.bitwise_or(cand, np.full_like(cand, 1 << bit))
        count[...] = 0
        for f in flat:
            cv2.add(count, 1, dst=count, mask=cv2.compare(f, trial, cv2.CMP_LT))
        np.copyto(cand, trial, where=count <= k)
    return cand.reshape(shape)


def w4_foreground(image: np.ndarray, n: np.ndarray, m: np.ndarray, d: np.ndarray, k: float) -> np.ndarray:
    """W4's test as the method means it: foreground where I < N - kD or I > M + kD (bool, per pixel)."""
    i = image.astype(np.float32)
    out = (i < n - k * d) | (i > m + k * d)
    return out.any(axis=2) if out.ndim == 3 else out


def w4_foreground_as_printed(
    image: np.ndarray, n: np.ndarray, m: np.ndarray, d: np.ndarray, k: float
) -> np.ndarray:
    """The test as printed in the source: |I - M| >= kD or |I - N| >= kD. Kept to show why it is wrong."""
    i = image.astype(np.float32)
    out = (np.abs(i - m) >= k * d) | (np.abs(i - n) >= k * d)
    return out.any(axis=2) if out.ndim == 3 else out


class W4Background:
    """Per-pixel W4 model over colour (HxWx3) or grey (HxW) uint8 frames. Deterministic; time from stamps."""

    def __init__(self, params: W4Params | None = None) -> None:
        self.p = params or W4Params()
        self.relearn()

    # ------------------------------------------------------------------------------------------- state
    def relearn(self) -> None:
        """Forget the model and start a new empty-scene training period at the next frame."""
        self.ready = False
        self._train_start_ns: int | None = None
        self._next_sample_ns = 0
        self._last_ns = 0
        self._prev: np.ndarray | None = None
        self._pairs: list[tuple[np.ndarray, np.ndarray]] = []
        self.gain = 1.0
        self._bg_prev: np.ndarray | None = None
        self._band = 0
        self._band_ns: list[int | None] = [None] * self.p.update_bands
        self._dilate_kernel = np.ones((9, 9), np.uint8)
        self._band_prev: dict[int, np.ndarray] = {}
        self._still_n: np.ndarray | None = None
        self.protect_boxes: list[tuple[int, int, int, int]] = []
        """bboxes (x, y, w, h) never absorbed into the background (the core sets the robot's)"""
        self.n = self.m = self.d = self.median = None
        self.last_normalized: np.ndarray | None = None

    @property
    def train_progress(self) -> float:
        """Fraction of the training period seen so far (1 when ready)."""
        if self.ready:
            return 1.0
        if self._train_start_ns is None or self._prev is None:
            return 0.0
        return min(1.0, (self._last_ns - self._train_start_ns) / (self.p.train_s * 1e9))

    # ------------------------------------------------------------------------------------------- training
    def learn(self, image: np.ndarray, stamp_ns: int) -> bool:
        """Add one frame of the empty-scene period; trains and returns True when the period is complete."""
        if self.ready:
            return True
        if self._train_start_ns is None:
            self._train_start_ns = stamp_ns
        self._last_ns = stamp_ns
        period_ns = self.p.train_s * 1e9
        if self._prev is not None and stamp_ns >= self._next_sample_ns:
            self._pairs.append((self._prev, image.copy()))
            self._next_sample_ns = stamp_ns + period_ns / self.p.train_max_samples
        self._prev = image.copy()
        if stamp_ns - self._train_start_ns >= period_ns and len(self._pairs) >= 3:
            self.train([a for a, _ in self._pairs], [b for _, b in self._pairs])
            self._pairs = []
            return True
        return False

    def train(self, prev_frames: list[np.ndarray], frames: list[np.ndarray]) -> None:
        """Fit N, M, D from frame pairs (prev_frames[i] is the frame just before frames[i]).

        All in uint8, frame by frame: the (lower) temporal median and the MAD are found by a bitwise
        binary search over the grey level (8 passes of counting), so no (samples x pixels) array is built.
        The median is one of the samples, so every pixel has at least one stationary sample."""
        cur = [np.ascontiguousarray(f) for f in frames]
        prev = [np.ascontiguousarray(f) for f in prev_frames]
        if self.p.normalize:  # take out global flicker between the training frames first
            g = self.p.gain_grid_px
            ref = np.median(np.stack([f[::g, ::g] for f in cur]).astype(np.float32), axis=0) + 1.0

            def flat(f: np.ndarray) -> np.ndarray:
                gain = float(np.median((f[::g, ::g].astype(np.float32) + 1.0) / ref))
                return cv2.convertScaleAbs(f, alpha=1.0 / gain)

            cur, prev = [flat(f) for f in cur], [flat(f) for f in prev]
        lam = _kth_smallest(cur, (len(cur) - 1) // 2)
        devs = [cv2.absdiff(f, lam) for f in cur]
        mad = _kth_smallest(devs, (len(cur) - 1) // 2)
        sig = np.float32(self.p.stationary_sigmas * 1.4826)
        tol = np.clip(np.maximum(mad * sig, self.p.stationary_floor), 0, 255).astype(np.uint8)
        n = np.full_like(lam, 255)
        m = np.zeros_like(lam)
        d = np.zeros_like(lam)
        for f, fp, dev in zip(cur, prev, devs, strict=True):
            still = cv2.compare(dev, tol, cv2.CMP_LE)
            still_prev = cv2.compare(cv2.absdiff(fp, lam), tol, cv2.CMP_LE)
            cv2.min(n, cv2.bitwise_or(f, cv2.bitwise_not(still)), dst=n)
            cv2.max(m, cv2.bitwise_and(f, still), dst=m)
            cv2.max(d, cv2.bitwise_and(cv2.absdiff(f, fp), cv2.bitwise_and(still, still_prev)), dst=d)
        self.set_model(*(x.astype(np.float32) for x in (lam, n, m, d)))

    def set_model(self, median: np.ndarray, n: np.ndarray, m: np.ndarray, d: np.ndarray) -> None:
        """Install a model: temporal median, N, M, D (float arrays of the frame's shape)."""
        self.median = median.astype(np.float32)
        self.n = n.astype(np.float32)
        self.m = m.astype(np.float32)
        self.d = np.maximum(d.astype(np.float32), np.float32(self.p.d_floor))
        kd = np.float32(self.p.k) * self.d
        self._span_lo = self.median - self.n + kd
        self._span_hi = self.m - self.median + kd
        self._ref = self.median.copy()
        self._still_n = np.zeros(self._ref.shape[:2], np.uint8)
        self._bounds()
        g = self.p.gain_grid_px
        self._ref_grid = self._ref[::g, ::g]
        self.ready = True

    def _bounds(self, rows: slice = slice(None)) -> None:
        """uint8 classification bounds ref - (lambda - N + kD) and ref + (M - lambda + kD) on some rows."""
        if rows == slice(None):
            self._lo, self._hi, self._shadow_lo, self._shadow_hi = (
                np.empty(self._ref.shape, np.uint8) for _ in range(4)
            )
        ref = self._ref[rows]
        lo, hi = self.p.shadow_ratio
        for out, v in (
            (self._lo, cv2.subtract(ref, self._span_lo[rows])),
            (self._hi, cv2.add(ref, self._span_hi[rows])),
            (self._shadow_lo, ref * np.float32(lo)),
            (self._shadow_hi, ref * np.float32(hi)),
        ):
            # clamp at 0 first: convertScaleAbs saturates at 255 but would fold negatives up
            out[rows] = cv2.convertScaleAbs(cv2.max(v, 0.0))

    # ------------------------------------------------------------------------------------------- per frame
    def normalize(self, image: np.ndarray) -> np.ndarray:
        """The frame scaled by one gain so its background matches the model's reference brightness."""
        if not self.p.normalize:
            return image
        g = self.p.gain_grid_px
        sub = image[::g, ::g]
        ref = self._ref_grid
        if self._bg_prev is not None:
            sel = self._bg_prev
            if sel.mean() > 0.2:
                sub, ref = sub[sel], ref[sel]
        gain = float((sub.sum(dtype=np.float64) + 1.0) / (ref.sum(dtype=np.float64) + 1.0))
        self.gain = gain
        if abs(gain - 1.0) < 0.004:
            return image
        return cv2.convertScaleAbs(image, alpha=1.0 / gain)

    def classify(self, image: np.ndarray) -> np.ndarray:
        """The W4 foreground mask (uint8 0/255) of a normalized frame, with shadows removed."""
        fg = cv2.bitwise_not(cv2.inRange(image, self._lo, self._hi))
        if self.p.shadow_suppression and image.ndim == 3:
            self._remove_shadows(image, fg)
        return fg

    def _remove_shadows(self, image: np.ndarray, fg: np.ndarray) -> None:
        """Clear foreground pixels whose every channel is darker than the reference by a ratio in the band."""
        x, y, w, h = cv2.boundingRect(fg)
        if w == 0 or h == 0:
            return
        roi = (slice(y, y + h), slice(x, x + w))
        shadow = cv2.inRange(image[roi], self._shadow_lo[roi], self._shadow_hi[roi])
        cv2.bitwise_and(fg[roi], cv2.bitwise_not(shadow), dst=fg[roi])

    def update(self, image: np.ndarray, fg: np.ndarray, stamp_ns: int) -> None:
        """Slow update of the reference where pixels stay background; remembers this frame's background.

        One horizontal band of rows per frame (round robin over update_bands), so the cost is the same every
        frame; each band moves by alpha = (time since that band's last update) / update_tau_s.
        """
        g = self.p.gain_grid_px
        self._bg_prev = fg[::g, ::g] == 0
        nb = self.p.update_bands
        h = fg.shape[0]
        b = self._band
        self._band = (b + 1) % nb
        last = self._band_ns[b]
        self._band_ns[b] = stamp_ns
        if last is None or stamp_ns <= last:
            return
        alpha = min(1.0, (stamp_ns - last) / 1e9 / self.p.update_tau_s)
        r0, r1 = b * h // nb, (b + 1) * h // nb
        m0, m1 = max(0, r0 - 4), min(h, r1 + 4)  # margin so the dilation sees foreground across the band edge
        keep = cv2.bitwise_not(cv2.dilate(fg[m0:m1], self._dilate_kernel))[r0 - m0 : r1 - m0]
        cv2.accumulateWeighted(image[r0:r1], self._ref[r0:r1], alpha, mask=keep)
        if self.p.absorb_s > 0:
            self._absorb(image, fg, r0, r1, (stamp_ns - last) / 1e9)
        self._bounds(slice(r0, r1))

    def _absorb(self, image: np.ndarray, fg: np.ndarray, r0: int, r1: int, dt_s: float) -> None:
        """W4's answer to objects that stop or are moved (and ghosts of things present while training): a
        foreground pixel whose value has stayed still for absorb_s becomes background. Pixels inside
        `protect_boxes` (the robot's blob) are never absorbed. Counts band updates (uint8, so absorb_s is
        at most 255 band periods)."""
        band = image[r0:r1]
        prev = self._band_prev.get(r0)
        self._band_prev[r0] = band.copy()
        if prev is None:
            return
        lv = self.p.absorb_steady_levels
        steady = cv2.inRange(
            cv2.absdiff(band, prev),
            (0, 0, 0) if band.ndim == 3 else 0,
            (lv, lv, lv) if band.ndim == 3 else lv,
        )
        grow = cv2.bitwise_and(fg[r0:r1], steady)
        pad = 8  # the robot may have moved a little since the frame its box comes from
        for x, y, w, h in self.protect_boxes:
            y0, y1 = max(y - pad, r0) - r0, min(y + h + pad, r1) - r0
            if y1 > y0:
                grow[y0:y1, max(x - pad, 0) : x + w + pad] = 0
        count = self._still_n[r0:r1]
        cv2.add(count, 1, dst=count, mask=grow)
        cv2.bitwise_and(count, grow, dst=count)
        need = min(255, max(1, int(np.ceil(self.p.absorb_s / max(dt_s, 1e-3)))))
        done = cv2.compare(count, need, cv2.CMP_GE)
        if cv2.countNonZero(done):
            np.copyto(self._ref[r0:r1], band, where=(done > 0)[..., None] if band.ndim == 3 else done > 0)
            count[done > 0] = 0

    def apply(self, image: np.ndarray, stamp_ns: int) -> np.ndarray | None:
        """One frame through the model: learn while learning (returns None), else the foreground mask."""
        if not self.ready:
            self.learn(image, stamp_ns)
            return None
        norm = self.normalize(image)
        fg = self.classify(norm)
        self.update(norm, fg, stamp_ns)
        self.last_normalized = norm
        return fg

    def absorb_region(self, region: np.ndarray, origin: tuple[int, int]) -> None:
        """Take the last frame's pixels of `region` (a mask whose [0, 0] is pixel `origin`) into the
        background at once: something there is known to be background now (a ghost)."""
        x, y = origin
        h, w = region.shape[:2]
        rows, cols = slice(y, y + h), slice(x, x + w)
        where = region > 0
        np.copyto(
            self._ref[rows, cols],
            self.last_normalized[rows, cols],
            where=where[..., None] if self._ref.ndim == 3 else where,
        )
        self._still_n[rows, cols][where] = 0
        self._bounds(rows)

    @property
    def reference(self) -> np.ndarray:
        """The current background reference image (float32, the frame's shape)."""
        return self._ref
