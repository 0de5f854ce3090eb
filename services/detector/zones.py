"""Autonomous targets: a non-robot track that stays in a watched image zone long enough becomes a target.

Dwell time is measured in frame stamps from the moment the track's contact point entered the zone; leaving
the zone resets it. Once raised, the target keeps the same target_id and follows the track: a new Target is
emitted whenever the contact point has moved by follow_px (or follow_every_s has passed). When the track ends
the target is left where it was last seen (the last place the intruder was is still worth a visit).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from services.detector.tracking import Track


@dataclass(frozen=True)
class Zone:
    """A watched polygon in image pixels."""

    name: str
    polygon: tuple[tuple[float, float], ...]

    def contains(self, pixel: tuple[float, float]) -> bool:
        """True if the pixel (u, v) is inside or on the polygon."""
        pts = np.asarray(self.polygon, np.float32).reshape(-1, 1, 2)
        return cv2.pointPolygonTest(pts, (float(pixel[0]), float(pixel[1])), False) >= 0


@dataclass(frozen=True)
class ZoneParams:
    """Autonomous-target settings (off unless enabled)."""

    enabled: bool = False
    zones: tuple[Zone, ...] = ()
    dwell_s: float = 3.0
    follow_px: float = 10.0
    follow_every_s: float = 1.0


@dataclass(frozen=True)
class RaisedTarget:
    """A target for the navigator: `new` the first time (raise an INTRUDER_SEEN alarm), else an update."""

    target_id: str
    track_id: int
    zone: str
    pixel: tuple[float, float]
    new: bool


class ZoneWatcher:
    """Follows non-robot tracks through the zones; returns the targets to (re)publish each frame."""

    def __init__(self, cam_id: str, params: ZoneParams | None = None) -> None:
        self.cam_id = cam_id
        self.p = params or ZoneParams()
        self._entered: dict[int, tuple[str, int]] = {}
        self._raised: dict[int, tuple[str, tuple[float, float], int]] = {}

    def update(self, tracks: list[Track], robot_track_ids: set[int], stamp_ns: int) -> list[RaisedTarget]:
        """This frame's new and moved targets."""
        if not self.p.enabled or not self.p.zones:
            return []
        live = {t.track_id for t in tracks}
        for tid in [t for t in self._entered if t not in live]:
            del self._entered[tid]
        for tid in [t for t in self._raised if t not in live]:
            del self._raised[tid]
        out: list[RaisedTarget] = []
        for tr in tracks:
            tid, pix = tr.track_id, tr.blob.contact
            if tid in robot_track_ids:
                self._entered.pop(tid, None)
                continue
            if tid in self._raised:
                target_id, last_pix, last_ns = self._raised[tid]
                moved = float(np.hypot(pix[0] - last_pix[0], pix[1] - last_pix[1]))
                if moved >= self.p.follow_px or stamp_ns - last_ns >= self.p.follow_every_s * 1e9:
                    self._raised[tid] = (target_id, pix, stamp_ns)
                    out.append(RaisedTarget(target_id, tid, "", pix, new=False))
                continue
            zone = next((z for z in self.p.zones if z.contains(pix)), None)
            if zone is None:
                self._entered.pop(tid, None)
                continue
            name, since_ns = self._entered.setdefault(tid, (zone.name, stamp_ns))
            if stamp_ns - since_ns >= self.p.dwell_s * 1e9:
                target_id = f"{self.cam_id}-t{tid}-{tr.first_ns // 1_000_000 % 1_000_000_000}"
                self._raised[tid] = (target_id, pix, stamp_ns)
                out.append(RaisedTarget(target_id, tid, name, pix, new=True))
        return out
