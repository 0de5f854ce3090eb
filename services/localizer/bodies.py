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

from services.localizer.raycast import cone_offsets_rad, sensor_poses


class BodyCaster:
    """Ranges to round bodies (x m, y m, radius m) from sonar poses, across the beam cone."""

    def __init__(
        self, max_range_m: float, cone_rad: float, cone_rays: int, max_incidence_rad: float | None
    ) -> None:
        self.max_range_m = max_range_m
        self.half_cone_rad = cone_rad / 2
        self.offsets_rad = cone_offsets_rad(cone_rad, cone_rays)
        self.cos_max_incidence = 0.0 if max_incidence_rad is None else math.cos(max_incidence_rad)

    def cast_poses(self, poses: np.ndarray, mounts: np.ndarray, bodies: np.ndarray) -> np.ndarray:
        """Nearest body echo (P, B) in metres for robot poses (P, 3) and mounts (B, 3); inf where none."""
        sx, sy, sh = sensor_poses(poses, mounts)
        out = np.full(sx.shape, np.inf)
        for cx, cy, r in np.asarray(bodies, dtype=np.float64).reshape(-1, 3):
            dx, dy = cx - sx, cy - sy
            dist = np.hypot(dx, dy)
            bearing = np.arctan2(dy, dx) - sh
            bearing = np.abs(bearing - 2 * math.pi * np.round(bearing / (2 * math.pi)))
            # Only beams whose cone can meet the circle at all (most particles are far from any peer).
            reach = (
                (dist > r)
                & (dist - r < self.max_range_m)
                & (bearing <= self.half_cone_rad + np.arcsin(np.minimum(1.0, r / np.maximum(dist, r))))
            )
            rows, cols = np.nonzero(reach)
            if not len(rows):
                continue
            ang = sh[rows, cols][:, None] + self.offsets_rad[None, :]
            ux, uy = np.cos(ang), np.sin(ang)
            ddx, ddy = dx[rows, cols][:, None], dy[rows, cols][:, None]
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
            out[rows, cols] = np.minimum(out[rows, cols], nearest)
        return out

    def cast_poses_mm(self, poses: np.ndarray, mounts: np.ndarray, bodies: np.ndarray) -> np.ndarray:
        """`cast_poses` in whole millimetres, no echo as the maximum range (int32)."""
        ranges = np.minimum(self.cast_poses(poses, mounts, bodies), self.max_range_m)
        return np.rint(ranges * 1000.0).astype(np.int32)
