"""Known round bodies in the sonar's view: the other robots, whose localizers publish where they are.

A second robot in a corridor is the largest thing the prior map lacks, and it moves: its echoes are short
readings that no pose on the map explains, so in company the filter's right pose loses to images of it now
and then. Each converged peer pose is a circle of the peer's radius; a beam's expected range is the nearer
of the map's and the circles' (the nearest returning ray across the beam cone, with the same specular rule
as the walls), so a peer's echo counts for the pose that explains it instead of against every pose.
"""

from __future__ import annotations

import math

import numpy as np

from services.localizer.raycast import cone_offsets_rad


class BodyCaster:
    """Ranges to round bodies (x m, y m, radius m) from sonar poses, across the beam cone."""

    def __init__(
        self, max_range_m: float, cone_rad: float, cone_rays: int, max_incidence_rad: float | None
    ) -> None:
        self.max_range_m = max_range_m
        self.cos_half, self.sin_half = math.cos(cone_rad / 2), math.sin(cone_rad / 2)
        offsets_rad = cone_offsets_rad(cone_rad, cone_rays)
        self.offset_cos, self.offset_sin = np.cos(offsets_rad)[None, :], np.sin(offsets_rad)[None, :]
        self.cos_max_incidence = 0.0 if max_incidence_rad is None else math.cos(max_incidence_rad)

    def cast_poses(self, poses: np.ndarray, mounts: np.ndarray, bodies: np.ndarray) -> np.ndarray:
        """Nearest body echo (P, B) in metres for robot poses (P, 3) and mounts (B, 3); inf where none."""
        out = np.full((len(poses), len(mounts)), np.inf)
        reach_m = self.max_range_m + float(np.max(np.hypot(mounts[:, 0], mounts[:, 1]), initial=0.0))
        mx, my = mounts[:, 0:1], mounts[:, 1:2]
        mc, ms = np.cos(mounts[:, 2:3]), np.sin(mounts[:, 2:3])
        for cx, cy, r in np.asarray(bodies, dtype=np.float64).reshape(-1, 3):
            # Only robots within range of the body, and then only beams whose cone can meet it: most
            # particles are far from any other robot, and a body fills a few beams of the rest.
            near = np.nonzero(np.hypot(poses[:, 0] - cx, poses[:, 1] - cy) < reach_m + r)[0]
            if not len(near):
                continue
            x, y, th = poses[near, 0], poses[near, 1], poses[near, 2]
            pc, ps = np.cos(th), np.sin(th)
            # Sensor positions and axis directions (B, N), the angle sums expanded (cheaper than trig on B·N).
            dx = cx - (x + pc * mx - ps * my)
            dy = cy - (y + ps * mx + pc * my)
            ax, ay = mc * pc - ms * ps, ms * pc + mc * ps
            d2 = dx * dx + dy * dy
            # The cone meets the circle when the centre's bearing β off the axis is within the half cone h
            # plus the circle's angular radius asin(r / d): d·cos β ≥ d·cos(h + asin(r / d)), which is
            # cos h · √(d² − r²) − r · sin h.
            limit = self.cos_half * np.sqrt(np.maximum(d2 - r * r, 0.0)) - self.sin_half * r
            reach = (d2 > r * r) & (d2 < (self.max_range_m + r) ** 2) & (dx * ax + dy * ay >= limit)
            beam, row = np.nonzero(reach)
            if not len(row):
                continue
            bx, by = ax[beam, row][:, None], ay[beam, row][:, None]
            ux = bx * self.offset_cos - by * self.offset_sin  # each ray of the cone (M, R)
            uy = by * self.offset_cos + bx * self.offset_sin
            ddx, ddy = dx[beam, row][:, None], dy[beam, row][:, None]
            along = ddx * ux + ddy * uy
            half_chord2 = r * r - (ddx * ddx + ddy * ddy - along * along)
            half_chord = np.sqrt(np.maximum(half_chord2, 0.0))
            t = along - half_chord
            returns = (
                (half_chord2 >= 0)
                & (t > 0)
                & (t <= self.max_range_m)
                & (half_chord >= self.cos_max_incidence * r)  # cos(incidence) = half chord / r
            )
            nearest = np.where(returns, t, np.inf).min(axis=1)
            pose = near[row]
            out[pose, beam] = np.minimum(out[pose, beam], nearest)
        return out

    def cast_poses_mm(self, poses: np.ndarray, mounts: np.ndarray, bodies: np.ndarray) -> np.ndarray:
        """`cast_poses` in whole millimetres, no echo as the maximum range (int32)."""
        ranges = np.minimum(self.cast_poses(poses, mounts, bodies), self.max_range_m)
        return np.rint(ranges * 1000.0).astype(np.int32)
