"""Which blob is the robot: evidence from blob motion against the robot's odometry, and a predicted pixel.

The method took the largest blob; a person walking by breaks that. Here every track earns, per robot,
  motion evidence -- an exponential average (time constant evidence_tau_s) of how well "the blob moves"
  agrees with "the robot drives" at each frame (both mapped to 0..1 by soft thresholds), blended with the
  Pearson correlation of blob image speed and robot speed over corr_window_s when both vary;
  prediction evidence -- optional: exp(-d^2 / 2 s^2) for the distance d from the blob's contact point to the
  pixel the mapping store predicts from the robot's pose, s^2 = uncertainty^2 + floor^2, relative to the
  best-fitting track, and weighted by how well that best track fits (a prediction near no blob says nothing);
  look evidence -- optional: how much the blob's colours resemble the robot's, learnt while it was
  confidently picked and alone (`split.py`).
The robot's confidence is the best track's score times how much it beats the runner-up and how long the
evidence has been gathered. Frames where neither the blob nor the robot moves count as watched time but
not as agreement. A blob too tall to be the robot (a person), a merge, or one whose contact is on
the frame's edge (the robot partly out of view) is never confident. Turning on the spot (no translation)
carries no information and is skipped.
"""

from __future__ import annotations

import bisect
from collections import deque
from dataclasses import dataclass, field

import numpy as np

from services.detector.tracking import Track


@dataclass(frozen=True)
class PickParams:
    """Robot-picker thresholds."""

    moving_v_mps: float = 0.05
    """robot translation speed at which it counts as half moving"""
    moving_pxps: float = 8.0
    """blob contact-point image speed at which it counts as half moving"""
    evidence_tau_s: float = 6.0
    prior: float = 0.3
    """a new track's motion evidence before anything is seen: probably not the robot"""
    keep_bonus: float = 0.05
    handover_px: float = 20.0
    handover_s: float = 3.0
    """a new track within handover_px of where the robot was confidently seen, less than handover_s ago,
    inherits its evidence (the robot reappearing after a person walked in front of it)"""
    """added to the score of the track picked for this robot in the previous frame (hysteresis)"""
    corr_window_s: float = 4.0
    min_evidence_s: float = 1.5
    """confidence ramps up over this much observed time"""
    odom_max_age_s: float = 0.5
    pred_sigma_floor_px: float = 8.0
    pred_weight: float = 0.5
    look_weight: float = 0.3
    """weight of the blob's resemblance to the robot's learnt colours, once they are known"""
    margin_full: float = 0.25
    """the winner must beat the runner-up by this much for full confidence"""
    gate: float = 0.5
    """confidence at or above which a sighting is `confident`"""
    part_confident_frac: float = 0.85
    unsure_cap: float = 0.9
    """a blob that is a merge ("rest"), or the robot's part cut out of one with less than part_confident_frac
    of it visible, gets at most unsure_cap x gate: published, never `confident` (its contact may be wrong)"""
    border_px: float = 1.0
    """a blob whose ground contact lies within this of the frame's edge is capped the same way: the robot
    is partly out of view there, and its contact the edge of the image, not the floor under it"""
    max_aspect: float = 2.2
    """a blob more than this many times taller than wide is capped the same way: a Pioneer (0.24 m tall,
    0.43 x 0.51 m) looks at most about 1.8 times taller than wide from a camera above the floor, a standing
    person 2-4 times from the oblique views security cameras have (raise it for a robot with a mast); such
    a blob's motion evidence may fall but not rise"""


def _soft(x: float, half: float) -> float:
    """0 below half/2, 1 above 3*half/2, linear between."""
    return float(np.clip((x - 0.5 * half) / half, 0.0, 1.0))


@dataclass
class _Evidence:
    value: float = 0.5
    observed_s: float = 0.0
    last_ns: int | None = None
    series: deque[tuple[int, float, float]] = field(default_factory=deque)
    """(stamp_ns, blob speed px/s, robot speed m/s) for the correlation"""


@dataclass(frozen=True)
class Pick:
    """The robot's blob in one frame."""

    robot_id: str
    track_id: int
    score: float
    confidence: float
    confident: bool


class RobotPicker:
    """Scores every track against every configured robot; picks at most one track per robot."""

    def __init__(self, robot_ids: list[str], params: PickParams | None = None) -> None:
        self.p = params or PickParams()
        self.robot_ids = list(robot_ids)
        self._odom: dict[str, deque[tuple[int, float, float]]] = {
            r: deque(maxlen=400) for r in self.robot_ids
        }
        self._ev: dict[tuple[str, int], _Evidence] = {}
        self._last_pick: dict[str, int] = {}
        self._last_seen: dict[str, tuple[int, tuple[float, float], _Evidence]] = {}

    def on_odometry(self, robot_id: str, stamp_ns: int, v_mps: float, omega_radps: float) -> None:
        """Record one odometry sample of a configured robot (others are ignored)."""
        q = self._odom.get(robot_id)
        if q is None or (q and stamp_ns <= q[-1][0]):
            return
        q.append((stamp_ns, abs(v_mps), abs(omega_radps)))

    def _robot_speed(self, robot_id: str, stamp_ns: int) -> tuple[float, float] | None:
        """(|v| m/s, |omega| rad/s) at stamp_ns, interpolated; None if no odometry close enough in time."""
        q = self._odom[robot_id]
        if not q:
            return None
        stamps = [s for s, _, _ in q]
        i = bisect.bisect_left(stamps, stamp_ns)
        max_age = self.p.odom_max_age_s * 1e9
        if i == len(q):
            s, v, w = q[-1]
            return (v, w) if stamp_ns - s <= max_age else None
        if i == 0:
            s, v, w = q[0]
            return (v, w) if s - stamp_ns <= max_age else None
        (s0, v0, w0), (s1, v1, w1) = q[i - 1], q[i]
        f = (stamp_ns - s0) / (s1 - s0)
        return (v0 + f * (v1 - v0), w0 + f * (w1 - w0))

    def _at_edge(self, contact: tuple[float, float], frame_size: tuple[int, int]) -> bool:
        """The contact point lies on the frame's edge (within border_px)."""
        (u, v), (w, h), b = contact, frame_size, self.p.border_px
        return u < b or v < b or u > w - 1 - b or v > h - 1 - b

    def _too_tall(self, track: Track) -> bool:
        """The blob is too tall for its width to be the robot (a person)."""
        w, h = track.blob.bbox[2], track.blob.bbox[3]
        return h > self.p.max_aspect * max(w, 1)

    def _update_evidence(self, ev: _Evidence, track: Track, robot_id: str, stamp_ns: int) -> None:
        dt = 0.0 if ev.last_ns is None else (stamp_ns - ev.last_ns) / 1e9
        ev.last_ns = stamp_ns
        speed = self._robot_speed(robot_id, stamp_ns)
        blob_pxps = track.image_speed_pxps(stamp_ns)
        if speed is None or blob_pxps is None or dt <= 0:
            return
        v, w = speed
        if v < 0.5 * self.p.moving_v_mps and w > 0.2:
            return  # turning on the spot: the contact point barely moves either way
        robot_moves, blob_moves = _soft(v, self.p.moving_v_mps), _soft(blob_pxps, self.p.moving_pxps)
        if robot_moves == 0.0 and blob_moves == 0.0:
            # Watched, but neither moving says nothing about which blob is the robot: a still blob beside a
            # waiting robot (a relit patch, a ghost, a parked box) must not earn the robot's evidence.
            ev.observed_s = min(ev.observed_s + dt, 10 * self.p.min_evidence_s)
            return
        agree = 1.0 - abs(robot_moves - blob_moves)
        ev.series.append((stamp_ns, blob_pxps, v))
        while ev.series and stamp_ns - ev.series[0][0] > self.p.corr_window_s * 1e9:
            ev.series.popleft()
        sample = agree
        if len(ev.series) >= 8:
            b = np.array([s[1] for s in ev.series])
            r = np.array([s[2] for s in ev.series])
            if b.std() > 1.0 and r.std() > 0.02:
                corr = float(np.corrcoef(b, r)[0, 1])
                sample = 0.5 * agree + 0.5 * max(corr, 0.0)
        a = min(1.0, dt / self.p.evidence_tau_s)
        if self._too_tall(track):
            # A person walking in step with the robot earns nothing by it: when its blob shrinks (it stops,
            # and only its feet and shadow stay foreground) it must not start out as the robot.
            sample = min(sample, ev.value)
        ev.value += a * (sample - ev.value)
        ev.observed_s = min(ev.observed_s + dt, 10 * self.p.min_evidence_s)

    def _new_evidence(self, rid: str, track: Track, stamp_ns: int) -> _Evidence:
        seen = self._last_seen.get(rid)
        if seen is not None:
            t_ns, (u, v), ev = seen
            near = np.hypot(track.blob.contact[0] - u, track.blob.contact[1] - v) <= self.p.handover_px
            if near and stamp_ns - t_ns <= self.p.handover_s * 1e9:
                return _Evidence(value=ev.value, observed_s=ev.observed_s)
        return _Evidence(value=self.p.prior)

    def _prediction_fit(
        self, pred: tuple[tuple[float, float], float] | None, tracks: list[Track]
    ) -> dict[int, float]:
        """track_id -> exp(-d^2 / 2 s^2) for the distance d of its contact point from the predicted pixel."""
        if pred is None:
            return {}
        (pu, pv), sigma = pred
        var = sigma**2 + self.p.pred_sigma_floor_px**2
        return {
            t.track_id: float(
                np.exp(-0.5 * ((t.blob.contact[0] - pu) ** 2 + (t.blob.contact[1] - pv) ** 2) / var)
            )
            for t in tracks
        }

    def pick(
        self,
        tracks: list[Track],
        stamp_ns: int,
        predictions: dict[str, tuple[tuple[float, float], float]] | None = None,
        resemblance: dict[int, dict[str, float]] | None = None,
        frame_size: tuple[int, int] | None = None,
    ) -> tuple[dict[int, float], list[Pick]]:
        """Score this frame's tracks. predictions: robot_id -> (predicted pixel (u, v), 1-sigma px);
        resemblance: track_id -> robot_id -> how much the blob's colours resemble the robot's (0..1);
        frame_size: (width, height) px, for the blobs cut by the frame's edge.

        Returns (track_id -> best robot score, one Pick per robot that has a candidate track).
        """
        predictions = predictions or {}
        resemblance = resemblance or {}
        live = {t.track_id for t in tracks}
        for key in [k for k in self._ev if k[1] not in live]:
            del self._ev[key]
        scores: dict[tuple[str, int], float] = {}
        for rid in self.robot_ids:
            near = self._prediction_fit(predictions.get(rid), tracks)
            # the prediction weighs as much as it fits its best track: one that fits no blob (a stale or
            # wrong mapping) leaves the motion evidence alone instead of pulling every score down
            w_pred = self.p.pred_weight * max(near.values(), default=0.0)
            for tr in tracks:
                ev = self._ev.get((rid, tr.track_id))
                if ev is None:
                    ev = self._ev[(rid, tr.track_id)] = self._new_evidence(rid, tr, stamp_ns)
                self._update_evidence(ev, tr, rid, stamp_ns)
                s = ev.value
                if w_pred > 0:
                    s = (1 - w_pred) * s + w_pred * near[tr.track_id] / max(near.values())
                look = resemblance.get(tr.track_id, {}).get(rid)
                if look is not None:
                    s = (1 - self.p.look_weight) * s + self.p.look_weight * look
                if self._last_pick.get(rid) == tr.track_id:
                    s = min(1.0, s + self.p.keep_bonus)
                scores[(rid, tr.track_id)] = s
        picks: list[Pick] = []
        taken: set[int] = set()
        order = sorted(
            self.robot_ids, key=lambda r: -max((scores[(r, t.track_id)] for t in tracks), default=0)
        )
        for rid in order:
            cands = sorted(
                ((scores[(rid, t.track_id)], t.track_id) for t in tracks if t.track_id not in taken),
                reverse=True,
            )
            if not cands:
                continue
            best, tid = cands[0]
            second = cands[1][0] if len(cands) > 1 else 0.0
            ev = self._ev[(rid, tid)]
            seen = min(1.0, ev.observed_s / self.p.min_evidence_s)
            if rid in predictions:
                seen = max(seen, 0.5)  # a prediction alone is evidence even before any motion is seen
            margin = min(1.0, (best - second) / self.p.margin_full)
            conf = float(np.clip(best * margin * seen, 0.0, 1.0))
            track = next(t for t in tracks if t.track_id == tid)
            blob = track.blob
            if (
                blob.merge == "rest"
                or (blob.merge == "part" and blob.visible_frac < self.p.part_confident_frac)
                or self._too_tall(track)
                or (frame_size is not None and self._at_edge(blob.contact, frame_size))
            ):
                conf = min(conf, self.p.unsure_cap * self.p.gate)
            taken.add(tid)
            self._last_pick[rid] = tid
            if conf >= self.p.gate:
                self._last_seen[rid] = (stamp_ns, blob.contact, ev)
            picks.append(Pick(rid, tid, best, conf, conf >= self.p.gate))
        per_track = {
            t.track_id: max((scores[(r, t.track_id)] for r in self.robot_ids), default=0.0) for t in tracks
        }
        return per_track, picks
