"""Persistent track ids for blobs: constant-velocity prediction and greedy nearest-neighbour association."""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field

import numpy as np

from services.detector.blobs import BlobFeatures


@dataclass(frozen=True)
class TrackParams:
    """Association gates and track lifetime."""

    gate_px: float = 40.0
    """a blob may join a track if its centroid is within gate_px (+ half the track's size) of the prediction"""
    max_missed_s: float = 1.0
    """a track not seen for this long (stamps) ends"""
    history_s: float = 6.0
    """how much contact-point history each track keeps (for the robot picker)"""


@dataclass
class Track:
    """One object followed across frames."""

    track_id: int
    blob: BlobFeatures
    first_ns: int
    last_ns: int
    velocity: tuple[float, float] = (0.0, 0.0)
    """centroid velocity, px/s"""
    history: deque[tuple[int, float, float]] = field(default_factory=deque)
    """(stamp_ns, contact u, contact v)"""

    def predict(self, stamp_ns: int, max_extrapolate_s: float = 0.3) -> tuple[float, float]:
        """Where the centroid should be at stamp_ns (extrapolated for at most max_extrapolate_s)."""
        dt = min((stamp_ns - self.last_ns) / 1e9, max_extrapolate_s)
        return (self.blob.centroid[0] + self.velocity[0] * dt, self.blob.centroid[1] + self.velocity[1] * dt)

    def image_speed_pxps(self, stamp_ns: int, window_s: float = 0.5) -> float | None:
        """Contact-point speed over about the last window_s, px/s; None if the track is too young."""
        if len(self.history) < 2:
            return None
        t_new, u_new, v_new = self.history[-1]
        for t, u, v in reversed(self.history):
            if (t_new - t) / 1e9 >= window_s:
                return float(np.hypot(u_new - u, v_new - v) / ((t_new - t) / 1e9))
        t, u, v = self.history[0]
        dt = (t_new - t) / 1e9
        if dt < window_s / 2:
            return None
        return float(np.hypot(u_new - u, v_new - v) / dt)


class Tracker:
    """Gives each blob a track id that persists while the object stays in view."""

    def __init__(self, params: TrackParams | None = None) -> None:
        self.p = params or TrackParams()
        self.tracks: dict[int, Track] = {}
        self._next_id = 1

    def reset(self) -> None:
        """Drop every track (after a relearn, say)."""
        self.tracks.clear()

    def update(self, blobs: list[BlobFeatures], stamp_ns: int) -> list[Track]:
        """Associate this frame's blobs with tracks; returns the track of each blob, in the blobs' order."""
        pairs: list[tuple[float, int, int]] = []
        for bi, b in enumerate(blobs):
            for tid, tr in self.tracks.items():
                pu, pv = tr.predict(stamp_ns)
                dist = float(np.hypot(b.centroid[0] - pu, b.centroid[1] - pv))
                size = 0.5 * float(np.hypot(tr.blob.bbox[2], tr.blob.bbox[3]))
                if dist <= self.p.gate_px + size:
                    # a blob of very different size is a worse match (merges and splits change the size)
                    change = abs(float(np.log(max(b.area_px, 1) / max(tr.blob.area_px, 1))))
                    pairs.append((dist * (1.0 + change), bi, tid))
        pairs.sort()
        assigned: dict[int, Track] = {}
        used: set[int] = set()
        for _, bi, tid in pairs:
            if bi in assigned or tid in used:
                continue
            used.add(tid)
            assigned[bi] = self._follow(self.tracks[tid], blobs[bi], stamp_ns)
        for bi, b in enumerate(blobs):
            if bi not in assigned:
                tr = Track(self._next_id, b, stamp_ns, stamp_ns)
                tr.history.append((stamp_ns, *b.contact))
                self.tracks[tr.track_id] = tr
                self._next_id += 1
                assigned[bi] = tr
        limit_ns = self.p.max_missed_s * 1e9
        for tid in [t for t, tr in self.tracks.items() if stamp_ns - tr.last_ns > limit_ns]:
            del self.tracks[tid]
        return [assigned[i] for i in range(len(blobs))]

    def _follow(self, tr: Track, b: BlobFeatures, stamp_ns: int) -> Track:
        dt = (stamp_ns - tr.last_ns) / 1e9
        ratio = b.area_px / max(tr.blob.area_px, 1)
        if not 0.7 <= ratio <= 1.4:
            tr.velocity = (0.0, 0.0)  # a merge or split: the centroid jump is not motion
        elif dt > 0:
            vu = (b.centroid[0] - tr.blob.centroid[0]) / dt
            vv = (b.centroid[1] - tr.blob.centroid[1]) / dt
            tr.velocity = (0.5 * tr.velocity[0] + 0.5 * vu, 0.5 * tr.velocity[1] + 0.5 * vv)
        tr.blob, tr.last_ns = b, stamp_ns
        tr.history.append((stamp_ns, *b.contact))
        keep_ns = self.p.history_s * 1e9
        while tr.history and stamp_ns - tr.history[0][0] > keep_ns:
            tr.history.popleft()
        return tr
