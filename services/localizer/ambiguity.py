"""The ambiguity test behind the converged flag: does another pose explain the recent sonar as well?

A symmetric building (a corridor between alike rooms, two rows of identical pillars) gives the sonar mirror
poses it cannot tell apart; the particle filter then settles on one of them, and its confidence (mass near
the estimate × beam agreement) is as high on the wrong mirror pose as on the right one. So before the
converged flag rises (and while it is set) the estimate is compared with its images under the map's own
symmetries:

    symmetries  rigid motions (rotation by a multiple of 90°, then a translation) that carry many wall
                corners of the map onto wall corners — found once per map by voting over corner pairs
    history     the last K updates' beams, each kept as the sonar's pose in the odometry frame and its range
    fit         the share of history beams whose range, ray-cast from a candidate pose carried back along
                the odometry, agrees with the reading within fit_tol_m
    rivals      the estimate's images under the symmetries (outside the exclusion zone), the best few refined
                on a small grid of offsets

`Ambiguity.verdict` gives the history fit of the estimate and of the best rival. The localizer raises the
flag only while the estimate leads by a margin, and moves half of the belief to a rival that leads it.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np

from services.localizer.particle_filter import FilterConfig, wrap
from services.localizer.raycast import Caster

Pose2 = tuple[float, float, float]
SCREEN_KEEP = 32  # rivals kept after the first screening


@dataclass(frozen=True)
class Verdict:
    """History fits of the main estimate and of the best rival pose (shares of beams in 0..1)."""

    main_fit: float
    rival_fit: float
    rival_pose: Pose2
    beams: int

    @property
    def lead(self) -> float:
        """How much better the estimate explains the history than any rival pose found."""
        return self.main_fit - self.rival_fit


def map_symmetries(
    segments: np.ndarray, cell_m: float = 0.1, min_votes: int = 2, per_rotation: int = 1000
) -> np.ndarray:
    """Rigid motions (φ rad, tx m, ty m) — p ↦ R(φ)p + t, φ a multiple of 90° — that carry at least
    `min_votes` wall corners onto wall corners (identity excluded), most votes first, ≤ per_rotation per φ."""
    corners = np.unique(np.round(segments.reshape(-1, 2), 2), axis=0)
    out: list[tuple[int, float, float, float]] = []
    for k in range(4):
        phi = k * math.pi / 2
        c, s = round(math.cos(phi)), round(math.sin(phi))
        rotated = corners @ np.array([[c, s], [-s, c]], dtype=np.float64)
        votes = (corners[None, :, :] - rotated[:, None, :]).reshape(-1, 2)
        cells, inverse, counts = np.unique(
            np.round(votes / cell_m).astype(np.int64), axis=0, return_inverse=True, return_counts=True
        )
        order = np.argsort(-counts)
        kept = 0
        for i in order:
            if counts[i] < min_votes or kept >= per_rotation:
                break
            if k == 0 and np.all(np.abs(cells[i]) <= 1):
                continue  # the identity
            t = votes[inverse.ravel() == i].mean(axis=0)
            out.append((int(counts[i]), phi, float(t[0]), float(t[1])))
            kept += 1
    out.sort(key=lambda r: -r[0])
    return np.array([r[1:] for r in out], dtype=np.float64).reshape(-1, 3)


class Ambiguity:
    """Scan history and the map's symmetries for one localizer."""

    def __init__(self, config: FilterConfig, segments: np.ndarray, caster: Caster):
        self.config = config
        self.caster = caster
        self.symmetries = map_symmetries(segments, min_votes=config.ambiguity_min_votes)
        # Per update: (sonar poses (B, 3) in the odometry frame, ranges (B,) m).
        self.history: deque[tuple[np.ndarray, np.ndarray]] = deque(maxlen=config.ambiguity_history_updates)
        d = np.linspace(-1.0, 1.0, 3)
        gx, gy, gt = np.meshgrid(d * 0.1, d * 0.1, d * 0.05, indexing="ij")
        self.offsets = np.column_stack([gx.ravel(), gy.ravel(), gt.ravel()])  # refinement grid, robot frame
        d5 = np.linspace(-0.4, 0.4, 5)
        gx, gy, gt = np.meshgrid(d5, d5, d * 0.1, indexing="ij")
        self.coarse_offsets = np.column_stack([gx.ravel(), gy.ravel(), gt.ravel()])
        self.coarse_penalty = 1e-3 * np.hypot(gx.ravel(), gy.ravel()) + 1e-3 * np.abs(gt.ravel())

    def reset(self) -> None:
        """Forget the history (odometry restarted)."""
        self.history.clear()

    def record(self, odom_now: Pose2, mounts: np.ndarray, ranges_m: np.ndarray) -> None:
        """Keep an update's beams: sonar poses (B, 3) in the robot frame at odom_now, ranges (B,) m."""
        self.history.append((_compose_many(odom_now, mounts), np.asarray(ranges_m, dtype=np.float64)))

    def images(self, pose: Pose2) -> np.ndarray:
        """The pose carried by every symmetry, outside the exclusion zone of the pose itself."""
        phi, tx, ty = self.symmetries.T
        c, s = np.cos(phi), np.sin(phi)
        out = np.column_stack(
            [c * pose[0] - s * pose[1] + tx, s * pose[0] + c * pose[1] + ty, wrap(pose[2] + phi)]
        )
        return out[~self.near(out, pose)]

    def near(self, poses: np.ndarray, pose: Pose2) -> np.ndarray:
        """True for the poses within the exclusion zone (distance and heading) of `pose`."""
        c = self.config
        d2 = (poses[:, 0] - pose[0]) ** 2 + (poses[:, 1] - pose[1]) ** 2
        turned = np.abs(wrap(poses[:, 2] - pose[2]))
        return (d2 <= c.ambiguity_exclusion_m**2) & (turned <= c.ambiguity_exclusion_rad)

    def verdict(self, main_pose: Pose2, odom_now: Pose2) -> Verdict | None:
        """History fit of the estimate and of its best rival; None before any history."""
        if not self.history:
            return None
        sensor_odom = np.concatenate([s for s, _ in self.history])
        ranges = np.concatenate([r for _, r in self.history])
        local = _relative_many(odom_now, sensor_odom)  # each history beam in the robot frame now
        step = max(1, len(ranges) // 32)
        main = np.asarray(main_pose, dtype=np.float64)[None, :]
        # The estimate gets the same search round it as each rival gets (below): the best of many poses
        # fits a noisy history better than one pose does, so an unsearched estimate loses to its images.
        main_fit = float(np.max(self._refined(main, local, ranges, step, keep_own=True)[1]))
        rivals = self.images(main_pose)
        if not len(rivals):
            return Verdict(main_fit, 0.0, main_pose, len(ranges))
        # Screen every rival on the latest two updates' beams plus a spread-out share of the history (the
        # recent beams forgive a rough image, the spread ones break the ties of a corridor); search a coarse
        # grid of offsets round the best (a symmetry that holds only roughly puts the image a few decimetres
        # off the other mode) on another share; refine the best few on a fine grid on all of it.
        recent = sum(len(r) for _, r in list(self.history)[-2:])
        if len(rivals) > SCREEN_KEEP:
            pick = np.r_[
                np.arange(len(ranges) - recent, len(ranges)), np.arange(step // 2, len(ranges), step)
            ]
            screen = self.history_fit(rivals, local[pick], ranges[pick])
            keep = np.argpartition(-screen, SCREEN_KEEP)[:SCREEN_KEEP]
            rivals, screen = rivals[keep], screen[keep]
        else:
            screen = np.zeros(len(rivals))
        poses, fits = self._refined(rivals, local, ranges, step, screen, self.config.ambiguity_candidates)
        i = int(np.argmax(fits))
        p = poses[i]
        return Verdict(main_fit, float(fits[i]), (float(p[0]), float(p[1]), float(p[2])), len(ranges))

    def _refined(
        self,
        poses: np.ndarray,
        local: np.ndarray,
        ranges: np.ndarray,
        step: int,
        bonus: np.ndarray | None = None,
        keep: int = 1,
        keep_own: bool = False,
    ) -> tuple[np.ndarray, np.ndarray]:
        """Search round each pose: its best coarse offset on every `step`-th history beam (ties go to the
        nearest: a corridor fits a shifted pose as well on few beams), then the best `keep` poses (by that fit
        plus half of `bonus`; with `keep_own`, the first pose itself as well) on the fine grid on all beams;
        the fine poses and their history fits."""
        n_off = len(self.coarse_offsets)
        coarse = _compose_grid(poses, self.coarse_offsets)
        fits = self.history_fit(coarse, local[::step], ranges[::step]).reshape(len(poses), n_off)
        best_offset = np.argmax(fits - self.coarse_penalty, axis=1)
        score = fits[np.arange(len(poses)), best_offset]
        if bonus is not None:
            score = score + 0.5 * bonus  # the screen breaks ties
        order = np.argsort(-score)[:keep]
        best = coarse.reshape(len(poses), n_off, 3)[order, best_offset[order]]
        if keep_own:
            best = np.concatenate([poses[:1], best])
        refined = _compose_grid(best, self.offsets)
        return refined, self.history_fit(refined, local, ranges)

    def history_fit(self, poses: np.ndarray, local: np.ndarray, ranges: np.ndarray) -> np.ndarray:
        """Share of history beams (sonar poses `local` in the current robot frame) each pose explains."""
        c, s = np.cos(poses[:, 2])[:, None], np.sin(poses[:, 2])[:, None]
        x = poses[:, 0:1] + c * local[None, :, 0] - s * local[None, :, 1]
        y = poses[:, 1:2] + s * local[None, :, 0] + c * local[None, :, 1]
        h = poses[:, 2:3] + local[None, :, 2]
        expected = self.caster.cast(x, y, h)
        measured = np.minimum(ranges, self.caster.max_range_m)[None, :]
        return np.mean(np.abs(expected - measured) <= self.config.fit_tol_m, axis=1)


def _compose_grid(poses: np.ndarray, offsets: np.ndarray) -> np.ndarray:
    """Every pose (N, 3) composed with every offset (M, 3): (N·M, 3)."""
    c, s = np.cos(poses[:, 2])[:, None], np.sin(poses[:, 2])[:, None]
    x = poses[:, 0:1] + c * offsets[None, :, 0] - s * offsets[None, :, 1]
    y = poses[:, 1:2] + s * offsets[None, :, 0] + c * offsets[None, :, 1]
    t = wrap(poses[:, 2:3] + offsets[None, :, 2])
    return np.column_stack([x.ravel(), y.ravel(), t.ravel()])


def _compose_many(a: Pose2, b: np.ndarray) -> np.ndarray:
    """a ∘ b for poses b (N, 3)."""
    c, s = math.cos(a[2]), math.sin(a[2])
    return np.column_stack(
        [a[0] + c * b[:, 0] - s * b[:, 1], a[1] + s * b[:, 0] + c * b[:, 1], wrap(a[2] + b[:, 2])]
    )


def _relative_many(a: Pose2, b: np.ndarray) -> np.ndarray:
    """Poses b (N, 3) in the frame of a (a⁻¹ ∘ b)."""
    c, s = math.cos(a[2]), math.sin(a[2])
    dx, dy = b[:, 0] - a[0], b[:, 1] - a[1]
    return np.column_stack([c * dx + s * dy, -s * dx + c * dy, wrap(b[:, 2] - a[2])])
