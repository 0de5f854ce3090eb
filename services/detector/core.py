"""The detector's whole per-frame pipeline as one pure class.

    normalize -> W4 classify (+ shadows) -> update -> clean (median, close) -> components + features
    -> absorb ghosts -> split merged blobs -> track -> pick the robot -> learn the robot's look -> watch zones
    -> Detections (+ targets, alarm events, debug mask)

No bus, no clock: time is each frame's stamp_ns; odometry and predicted pixels come in as arguments.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from schemas.messages import Blob, Detections, Odometry, RobotSighting
from services.detector.background import W4Background, W4Params
from services.detector.blobs import BlobExtractor, BlobFeatures, BlobParams
from services.detector.ghosts import GhostParams, is_ghost, outline_edges
from services.detector.robot_pick import PickParams, RobotPicker
from services.detector.split import MergeSplitter, SplitParams
from services.detector.tracking import Tracker, TrackParams
from services.detector.zones import RaisedTarget, ZoneParams, ZoneWatcher


@dataclass(frozen=True)
class DetectorConfig:
    """Everything the pipeline needs to know."""

    cam_id: str
    robot_ids: tuple[str, ...] = ()
    w4: W4Params = field(default_factory=W4Params)
    blobs: BlobParams = field(default_factory=BlobParams)
    tracks: TrackParams = field(default_factory=TrackParams)
    pick: PickParams = field(default_factory=PickParams)
    split: SplitParams = field(default_factory=SplitParams)
    zones: ZoneParams = field(default_factory=ZoneParams)
    ghosts: GhostParams = field(default_factory=GhostParams)
    flood_frac: float = 0.5
    flood_s: float = 5.0
    """a mask more than flood_frac foreground for flood_s (the camera moved, the lights changed beyond
    what normalization follows) means the model is wrong: relearn"""


@dataclass(frozen=True)
class FrameResult:
    """What one frame produced."""

    detections: Detections
    mask: np.ndarray | None
    """the cleaned foreground mask (uint8 0/255), None while learning"""
    targets: list[RaisedTarget]


class DetectorCore:
    """One camera's detector. Feed frames in stamp order with `step`; odometry with `on_odometry`."""

    def __init__(self, config: DetectorConfig) -> None:
        self.cfg = config
        self.background = W4Background(config.w4)
        self.extractor = BlobExtractor(config.blobs)
        self.tracker = Tracker(config.tracks)
        self.picker = RobotPicker(list(config.robot_ids), config.pick)
        self.splitter = MergeSplitter(self.extractor, config.split)
        self.zones = ZoneWatcher(config.cam_id, config.zones)
        self._shape: tuple[int, ...] | None = None
        self._last_ns: int | None = None
        self._flood_since_ns: int | None = None
        self.auto_relearns = 0
        self.ghosts_absorbed = 0

    def relearn(self) -> None:
        """Start a new empty-scene training period at the next frame."""
        self.background.relearn()
        self.tracker.reset()
        self.splitter.reset()

    def _absorbed_ghost(self, blob: BlobFeatures, labels: np.ndarray, origin: tuple[int, int]) -> bool:
        """Whether the blob is a ghost (`ghosts.py`), which is then taken into the background. The robot's
        protected box is not tested: it stands still there knowingly."""
        bg = self.background
        x, y, w, h = blob.bbox
        for px, py, pw, ph in bg.protect_boxes:
            if x < px + pw and px < x + w and y < py + ph and py < y + h:
                return False
        pad = self.cfg.ghosts.band_px + 1
        frame_h, frame_w = bg.last_normalized.shape[:2]
        x0, y0 = max(x - pad, 0), max(y - pad, 0)
        x1, y1 = min(x + w + pad, frame_w), min(y + h + pad, frame_h)
        ox, oy = origin
        region = np.zeros((y1 - y0, x1 - x0), np.uint8)
        # the label image covers the mask's foreground box only; the window may reach past it
        lx0, ly0 = max(x0, ox), max(y0, oy)
        lx1, ly1 = min(x1, ox + labels.shape[1]), min(y1, oy + labels.shape[0])
        region[ly0 - y0 : ly1 - y0, lx0 - x0 : lx1 - x0] = (
            labels[ly0 - oy : ly1 - oy, lx0 - ox : lx1 - ox] == blob.label
        )
        window = (slice(y0, y1), slice(x0, x1))
        edges = outline_edges(
            bg.last_normalized[window], bg.reference[window], region, self.cfg.ghosts.band_px
        )
        if not is_ghost(*edges, self.cfg.ghosts):
            return False
        bg.absorb_region(region, (x0, y0))
        self.ghosts_absorbed += 1
        return True

    def on_odometry(self, odom: Odometry) -> None:
        """Record a robot's odometry (speed is what the picker correlates with)."""
        self.picker.on_odometry(odom.robot_id, odom.stamp_ns, odom.v_mps, odom.omega_radps)

    def step(
        self,
        image: np.ndarray,
        stamp_ns: int,
        frame_seq: int,
        predictions: dict[str, tuple[tuple[float, float], float]] | None = None,
    ) -> FrameResult:
        """One frame through the pipeline. predictions: robot_id -> (predicted pixel, 1-sigma px).

        Raises ValueError for a frame older than the last one or of an unusable shape.
        """
        if image.dtype != np.uint8 or image.ndim not in (2, 3) or (image.ndim == 3 and image.shape[2] != 3):
            raise ValueError(f"expected a uint8 BGR or grey image, got {image.dtype} {image.shape}")
        if self._last_ns is not None and stamp_ns <= self._last_ns:
            raise ValueError(f"frame stamp {stamp_ns} is not after the previous {self._last_ns}")
        if self._shape is not None and image.shape != self._shape:
            self.relearn()  # the camera's resolution or colour changed: the old model means nothing
        self._shape, self._last_ns = image.shape, stamp_ns
        h, w = image.shape[:2]
        raw = self.background.apply(image, stamp_ns)
        if raw is None:
            det = Detections(
                stamp_ns=stamp_ns, cam_id=self.cfg.cam_id, frame_seq=frame_seq, width=w, height=h,
                model_state="learning", foreground_frac=0.0,
            )  # fmt: skip
            return FrameResult(det, None, [])
        mask = self.extractor.clean(raw)
        frac = float(np.count_nonzero(mask)) / (w * h)
        if frac > self.cfg.flood_frac:
            self._flood_since_ns = self._flood_since_ns or stamp_ns
            if stamp_ns - self._flood_since_ns >= self.cfg.flood_s * 1e9:
                self._flood_since_ns = None
                self.auto_relearns += 1
                self.relearn()
        else:
            self._flood_since_ns = None
        feats, labels = self.extractor.extract(mask)
        origin = self.extractor.label_origin
        if self.cfg.ghosts.enabled and self.background.ready:  # (not if this frame made it relearn)
            feats = [b for b in feats if not self._absorbed_ghost(b, labels, origin)]
        feats = self.splitter.split(feats, image, labels, origin, stamp_ns)
        tracks = self.tracker.update(feats, stamp_ns)
        looks = {t.track_id: self.splitter.resemblance(t.blob, image, labels, origin) for t in tracks}
        per_track, picks = self.picker.pick(tracks, stamp_ns, predictions, looks, (w, h))
        by_track = {t.track_id: t for t in tracks}
        for p in picks:
            if p.confident:
                t = by_track[p.track_id]
                self.splitter.learn(p.robot_id, t.blob, t.velocity, image, labels, origin, stamp_ns)
        targets = self.zones.update(tracks, {p.track_id for p in picks if p.confident}, stamp_ns)
        blobs = tuple(
            Blob(
                track_id=t.track_id,
                area_px=b.area_px,
                bbox=b.bbox,
                centroid=b.centroid,
                contact=b.contact,
                robot_score=float(np.clip(per_track.get(t.track_id, 0.0), 0.0, 1.0)),
            )
            for b, t in zip(feats, tracks, strict=True)
        )
        contacts = {t.track_id: b.contact for b, t in zip(feats, tracks, strict=True)}
        # One sighting per robot, most confident first; a blob claimed by two robots goes to the surer one.
        distinct, claimed = [], set()
        for p in sorted(picks, key=lambda p: -p.confidence):
            if p.track_id not in claimed:
                claimed.add(p.track_id)
                distinct.append(p)
        sightings = tuple(
            RobotSighting(
                track_id=p.track_id,
                robot_id=p.robot_id,
                contact=contacts[p.track_id],
                confidence=p.confidence,
                confident=p.confident,
            )
            for p in distinct
        )
        robot = sightings[0] if sightings else None
        self.background.protect_boxes = [
            b.bbox
            for b, t in zip(feats, tracks, strict=True)
            if t.track_id in {p.track_id for p in picks if p.confident}
        ]
        det = Detections(
            stamp_ns=stamp_ns, cam_id=self.cfg.cam_id, frame_seq=frame_seq, width=w, height=h,
            model_state="ready", foreground_frac=frac,
            blobs=blobs, robot=robot, robots=sightings,
        )  # fmt: skip
        return FrameResult(det, mask, targets)
