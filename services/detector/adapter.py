"""The detector service: `intercept service detector --id cam0 [--config FILE]`, one instance per camera.

Subscribes `cam/<cam>/frame` (latest only), `robot/<id>/odom` and `robot/<id>/pose` of the configured robots
and `cam/<cam>/command` (relearn); publishes Detections on `cam/<cam>/detections` for every frame, a debug
mask at a low rate on `cam/<cam>/mask`, and -- when autonomous targets are enabled -- Targets on
`target/<cam>` with an INTRUDER_SEEN event. Every `predict_period_s` it asks the mapping store
(`map/<cam>/lookup`, ground -> pixel, answered later without holding up frames) where each robot's latest
converged pose should appear; the answer is handed to the core as a predicted pixel with its uncertainty,
grown with the pose's age.
"""

from __future__ import annotations

import cv2
from pydantic import BaseModel, Field

from schemas.messages import (
    CameraFrame,
    Detections,
    DetectorCommand,
    EventKind,
    LookupReply,
    LookupRequest,
    Odometry,
    PixelFormat,
    PoseEstimate,
    Target,
    TargetSource,
)
from services.camera.core import decode_image
from services.detector.background import W4Params
from services.detector.blobs import BlobParams
from services.detector.core import DetectorConfig, DetectorCore
from services.detector.robot_pick import PickParams
from services.detector.split import SplitParams
from services.detector.zones import Zone, ZoneParams
from services.runtime import ServiceContext, ServiceSettings
from services.runtime.defaults import default_of

SERVICE = "detector"


class ZoneSetting(BaseModel):
    """A watched image zone: a polygon of (u, v) pixels."""

    name: str = Field(min_length=1, max_length=64, description="the zone's name, in targets and events")
    polygon: list[tuple[float, float]] = Field(
        min_length=3,
        description="its corners, (u, v) pixels of the camera's image",
        json_schema_extra={"unit": "px"},
    )


class Settings(ServiceSettings):
    """Detector settings: the background model, blobs, which blob is which robot, autonomous targets."""

    cam_id: str | None = Field(default=None, description="the camera's id on the bus; null: the instance id")
    robots: list[str] = Field(
        default_factory=lambda: ["r1"], description="robot ids whose blobs to find (their odometry and poses)"
    )
    train_s: float = Field(
        default=default_of(W4Params, "train_s"),
        gt=0,
        description="empty-scene training period, in frame-stamp time",
        json_schema_extra={"unit": "s"},
    )
    k: float = Field(
        default=default_of(W4Params, "k"),
        gt=0,
        description="W4's threshold: foreground is more than k·D below the minimum or above the maximum",
    )
    d_floor: float = Field(
        default=default_of(W4Params, "d_floor"),
        ge=0,
        description="floor on D (the largest inter-frame difference learnt per pixel)",
        json_schema_extra={"unit": "grey levels"},
    )
    normalize: bool = Field(
        default=default_of(W4Params, "normalize"),
        description="divide each frame by one gain (global lighting)",
    )
    shadow_suppression: bool = Field(
        default=default_of(W4Params, "shadow_suppression"),
        description="a foreground pixel uniformly darker than the reference (a cast shadow) is not foreground",
    )
    update_tau_s: float = Field(
        default=default_of(W4Params, "update_tau_s"),
        gt=0,
        description="time constant of the reference's slow update (background pixels only)",
        json_schema_extra={"unit": "s"},
    )
    median_ksize: int = Field(
        default=default_of(BlobParams, "median_ksize"),
        ge=0,
        description="median filter on the mask (odd; 0 or 1: off)",
        json_schema_extra={"unit": "px"},
    )
    close_ksize: int = Field(
        default=default_of(BlobParams, "close_ksize"),
        ge=0,
        description="morphological closing of the mask, rejoining one object's fragments (0: off)",
        json_schema_extra={"unit": "px"},
    )
    min_area_px: int = Field(
        default=default_of(BlobParams, "min_area_px"),
        ge=1,
        description="smaller blobs are dropped",
        json_schema_extra={"unit": "px²"},
    )
    down: tuple[float, float] = Field(
        default=default_of(BlobParams, "down"),
        description="the image's down direction (u, v), along which a blob's ground contact is its lowest point",
    )
    confidence_gate: float = Field(
        default=default_of(PickParams, "gate"),
        ge=0,
        le=1,
        description="a robot sighting at or above this confidence is `confident` (the mapping store uses it)",
    )
    split_merged: bool = Field(
        default=default_of(SplitParams, "enabled"),
        description="cut a robot's part out of a blob it shares with a person (split.py)",
    )
    autonomous_targets: bool = Field(
        default=default_of(ZoneParams, "enabled"),
        description="raise targets from tracks dwelling in the zones",
    )
    zones: list[ZoneSetting] = Field(default_factory=list, description="watched zones (autonomous targets)")
    dwell_s: float = Field(
        default=default_of(ZoneParams, "dwell_s"),
        gt=0,
        description="a track (not a robot) this long in a zone becomes a target",
        json_schema_extra={"unit": "s"},
    )
    mask_rate_hz: float = Field(
        default=1.0,
        gt=0,
        description="debug mask publishing rate on cam/<cam>/mask",
        json_schema_extra={"unit": "Hz"},
    )
    predict: bool = Field(default=True, description="ask the mapping store where each robot should appear")
    predict_period_s: float = Field(
        default=0.5, gt=0, description="how often to ask the mapping store", json_schema_extra={"unit": "s"}
    )
    predict_max_age_s: float = Field(
        default=1.5,
        gt=0,
        description="a prediction from a pose older than this (by stamp) is not used",
        json_schema_extra={"unit": "s"},
    )
    predict_lag_pxps: float = Field(
        default=40.0,
        ge=0,
        description="extra uncertainty of a prediction per second of its pose's age",
        json_schema_extra={"unit": "px/s"},
    )


def core_config(cam_id: str, s: Settings) -> DetectorConfig:
    """The core's configuration from the service settings."""
    return DetectorConfig(
        cam_id=cam_id,
        robot_ids=tuple(s.robots),
        w4=W4Params(
            k=s.k,
            d_floor=s.d_floor,
            train_s=s.train_s,
            normalize=s.normalize,
            shadow_suppression=s.shadow_suppression,
            update_tau_s=s.update_tau_s,
        ),
        blobs=BlobParams(
            median_ksize=s.median_ksize, close_ksize=s.close_ksize, min_area_px=s.min_area_px, down=s.down
        ),
        pick=PickParams(gate=s.confidence_gate),
        split=SplitParams(enabled=s.split_merged),
        zones=ZoneParams(
            enabled=s.autonomous_targets,
            zones=tuple(Zone(z.name, tuple(z.polygon)) for z in s.zones),
            dwell_s=s.dwell_s,
        ),
    )


class Detector:
    """Everything runs on the service's one worker thread."""

    def __init__(self, ctx: ServiceContext, s: Settings) -> None:
        self.ctx, self.s = ctx, s
        self.cam_id = s.cam_id or ctx.instance_id
        self.core = DetectorCore(core_config(self.cam_id, s))
        keys = ctx.keys
        self.det_pub = ctx.publisher(keys.detections(self.cam_id), Detections)
        self.mask_pub = ctx.publisher(keys.mask(self.cam_id), CameraFrame, kind="frame")
        self.target_pub = ctx.publisher(keys.target(self.cam_id), Target, kind="command")
        self.last_mask_ns: int | None = None
        self.state = ""
        self.auto_relearns = 0
        self.poses: dict[str, PoseEstimate] = {}
        self.predicted: dict[str, tuple[int, tuple[float, float], float]] = {}
        """robot -> (pose stamp ns, pixel, 1-sigma px)"""

    # ------------------------------------------------------------------------------------ inputs
    def on_frame(self, frame: CameraFrame, key: str) -> None:
        if frame.cam_id != self.cam_id:
            self.ctx.count_drop(key, f"frame of camera {frame.cam_id}, expected {self.cam_id}")
            return
        try:
            image = decode_image(frame)
            result = self.core.step(image, frame.stamp_ns, frame.seq, self._predictions(frame.stamp_ns))
        except ValueError as exc:
            self.ctx.count_drop(key, f"bad frame: {exc}")
            return
        self.det_pub.put(result.detections)
        if self.core.auto_relearns != self.auto_relearns:
            self.auto_relearns = self.core.auto_relearns
            self.ctx.log.warning("mask flooded for %g s: relearning the background", self.core.cfg.flood_s)
        state = result.detections.model_state
        if state != self.state:
            self.state = state
            if state == "learning":
                self.ctx.set_status("degraded", f"learning the background ({self.s.train_s:g} s)")
            else:
                self.ctx.set_status("ok")
                self.ctx.log.info("background model ready")
        for t in result.targets:
            self.target_pub.put(
                Target(
                    stamp_ns=frame.stamp_ns,
                    target_id=t.target_id,
                    cam_id=self.cam_id,
                    pixel=t.pixel,
                    source=TargetSource.DETECTOR,
                    track_id=t.track_id,
                )  # fmt: skip
            )
            if t.new:
                self.ctx.event(
                    EventKind.INTRUDER_SEEN, f"track {t.track_id} stayed {self.s.dwell_s:g} s in zone {t.zone}",
                    severity="alarm", cam_id=self.cam_id, target_id=t.target_id, track_id=t.track_id,
                    pixel=t.pixel,
                )  # fmt: skip
        self._maybe_publish_mask(result.mask, frame)

    def _maybe_publish_mask(self, mask, frame: CameraFrame) -> None:  # noqa: ANN001 - ndarray or None
        if mask is None:
            return
        period_ns = 1e9 / self.s.mask_rate_hz
        if self.last_mask_ns is not None and frame.stamp_ns - self.last_mask_ns < period_ns:
            return
        self.last_mask_ns = frame.stamp_ns
        ok, buf = cv2.imencode(".jpg", mask, [cv2.IMWRITE_JPEG_QUALITY, 70])
        if ok:
            h, w = mask.shape
            self.mask_pub.put(
                CameraFrame(
                    stamp_ns=frame.stamp_ns,
                    cam_id=self.cam_id,
                    seq=frame.seq,
                    width=w,
                    height=h,
                    pixel_format=PixelFormat.JPEG,
                    pixels=buf.tobytes(),
                )  # fmt: skip
            )

    def on_odom(self, odom: Odometry, key: str) -> None:
        self.core.on_odometry(odom)

    def on_pose(self, pose: PoseEstimate, key: str) -> None:
        if pose.converged:
            self.poses[pose.robot_id] = pose

    def on_command(self, cmd: DetectorCommand, key: str) -> None:
        if cmd.cam_id != self.cam_id:
            self.ctx.count_drop(key, f"command for camera {cmd.cam_id}")
            return
        if cmd.action == "relearn":
            self.core.relearn()
            self.ctx.log.info("relearning the background (%g s from the next frame)", self.s.train_s)

    # ------------------------------------------------------------------------------------ predictions
    def _predictions(self, stamp_ns: int) -> dict[str, tuple[tuple[float, float], float]]:
        out = {}
        for rid, (pose_ns, pixel, sigma) in self.predicted.items():
            age_s = abs(stamp_ns - pose_ns) / 1e9
            if age_s <= self.s.predict_max_age_s:
                out[rid] = (pixel, sigma + self.s.predict_lag_pxps * age_s)
        return out

    def ask_predictions(self) -> None:
        """Ask the mapping store where each robot's latest converged pose appears in this camera."""
        key = self.ctx.keys.lookup(self.cam_id)
        for pose in list(self.poses.values()):
            req = LookupRequest(
                stamp_ns=pose.stamp_ns, cam_id=self.cam_id, direction="ground_to_pixel",
                point=(pose.x_m, pose.y_m), robot_heading_rad=pose.theta_rad, robot_id=pose.robot_id,
            )  # fmt: skip
            self.ctx.request(
                key,
                req,
                LookupReply,
                lambda replies, failure, pose=pose: self._on_prediction(pose, replies, failure),
                timeout_s=0.3,
            )

    def _on_prediction(self, pose: PoseEstimate, replies: list[LookupReply], failure: str) -> None:
        if failure:  # a missing mapping store is normal
            self.ctx.log.debug("lookup failed: %s", failure)
        good = [r for r in replies if r.known and r.point is not None]
        if good:
            r = good[0]
            sigma = float(r.uncertainty if r.uncertainty is not None else 20.0)
            self.predicted[pose.robot_id] = (pose.stamp_ns, (float(r.point[0]), float(r.point[1])), sigma)


def start(ctx: ServiceContext, settings: Settings) -> None:
    """Declare the detector's subscriptions and publishers."""
    det = Detector(ctx, settings)
    keys = ctx.keys
    ctx.subscribe(keys.frame(det.cam_id), CameraFrame, det.on_frame, latest_only=True)
    ctx.subscribe(keys.detector_command(det.cam_id), DetectorCommand, det.on_command)
    for rid in settings.robots:
        ctx.subscribe(keys.odom(rid), Odometry, det.on_odom)
        ctx.subscribe(keys.pose(rid), PoseEstimate, det.on_pose)
    if settings.predict:
        ctx.every(settings.predict_period_s, det.ask_predictions)
