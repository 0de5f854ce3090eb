"""Bus adapter of the mapping store: `intercept service mapstore --id main --config FILE` (`robot_model`, the
robots' parameter file, is required).

Subscribes to detections (one camera, a list, or all via a wildcard), poses and odometry; every message is handed to
the core in arrival order, batched per worker-queue drain: one SQLite commit per batch, THEN each accepted
sample is published on `map/<cam>/sample` (a published sample is a committed one). Answers lookups on one
wildcard queryable `map/*/lookup`; publishes `map/<cam>/coverage` every `coverage_period_s`.
"""

from __future__ import annotations

from collections import Counter
from pathlib import Path
from typing import Literal

from pydantic import Field

from schemas.messages import (
    CorrespondenceSample,
    Coverage,
    Detections,
    LookupReply,
    LookupRequest,
    Message,
    Odometry,
    PoseEstimate,
)
from schemas.robot_model import robot_model
from services.mapstore.core import CoreConfig, MapStore
from services.mapstore.direction import Footprint
from services.mapstore.fitted import FitConfig
from services.mapstore.ingest import IngestConfig
from services.mapstore.storage import SampleRow, SampleStore
from services.mapstore.table import TableConfig
from services.runtime import ServiceContext, ServiceSettings
from services.runtime.defaults import default_of

SERVICE = "mapstore"


class Settings(ServiceSettings):
    """Mapping-store settings: the sample file, what to listen to, the robots' footprints, the tables."""

    db_path: Path = Field(
        default=Path("var/mapstore/samples.db"), description="the SQLite sample file (made if missing)"
    )
    synchronous: Literal["FULL", "NORMAL"] = Field(
        default=default_of(SampleStore, "synchronous"),
        description="SQLite synchronous: FULL survives a power cut, NORMAL only a killed process",
    )
    cameras: list[str] = Field(
        default_factory=lambda: ["all"],
        description='camera ids to serve, or ["all"] (a wildcard subscription)',
    )
    robots: list[str] = Field(
        default_factory=lambda: ["all"], description='robot ids to pair with, or ["all"]'
    )
    robot_model: str = Field(
        description="robot parameter file giving the footprint of robots not in robot_models: a name in "
        "deploy/robots (p3dx) or a path",
        json_schema_extra={"file": "robot_model"},
    )
    robot_models: dict[str, str] = Field(
        default_factory=dict,
        description="per robot: robot id -> parameter file (a name in deploy/robots or a path)",
        json_schema_extra={"file": "robot_model"},
    )
    footprint: Literal["box", "circle"] = Field(
        default="box", description="near-edge model: the body's box, or a circle of the model's radius_m"
    )
    max_skew_ms: float = Field(
        default=default_of(IngestConfig, "max_skew_ns") / 1e6,
        gt=0,
        description="a sighting pairs only with odometry (or, without odometry, a pose) this close in time",
        json_schema_extra={"unit": "ms"},
    )
    max_pose_age_ms: float = Field(
        default=default_of(IngestConfig, "max_pose_age_ns") / 1e6,
        ge=0,
        description="with odometry: the farthest a pose is carried to a sighting's stamp",
        json_schema_extra={"unit": "ms"},
    )
    use_odometry: bool = Field(
        default=True, description="subscribe to robot/<id>/odom to carry poses to sighting stamps"
    )
    bucket_radius_px: float = Field(
        default=default_of(TableConfig, "bucket_radius_px"),
        gt=0,
        description="the published (bucket) method's averaging radius",
        json_schema_extra={"unit": "px"},
    )
    reservoir_max: int = Field(
        default=default_of(TableConfig, "reservoir_max"),
        ge=1,
        description="samples per camera kept in memory for fitting (a reservoir sample of all)",
    )
    robust_method: Literal["RANSAC", "LMEDS"] = Field(
        default=default_of(FitConfig, "robust_method"), description="the homography's robust fit"
    )
    ransac_thresh_m: float = Field(
        default=default_of(FitConfig, "ransac_thresh_m"),
        gt=0,
        description="RANSAC's inlier threshold, on the ground",
        json_schema_extra={"unit": "m"},
    )
    coverage_period_s: float = Field(
        default=1.0, gt=0, description="map/<cam>/coverage publishing period", json_schema_extra={"unit": "s"}
    )
    refit_period_s: float = Field(
        default=2.0,
        gt=0,
        description="how often tables that grew enough are refitted",
        json_schema_extra={"unit": "s"},
    )
    max_cameras: int = Field(
        default=default_of(CoreConfig, "max_cameras"),
        ge=1,
        description="tables at most (about 20 MB each at 640 x 480): stray camera ids cannot grow it unbounded",
    )


def core_config(s: Settings) -> CoreConfig:
    """The core's configuration from the settings."""
    every = "all" in s.robots
    box = s.footprint == "box"
    return CoreConfig(
        ingest=IngestConfig(
            max_skew_ns=int(s.max_skew_ms * 1e6),
            max_pose_age_ns=int(s.max_pose_age_ms * 1e6),
            robot_radius_m={r: robot_model(m).radius_m for r, m in s.robot_models.items()},
            default_radius_m=robot_model(s.robot_model).radius_m,
            robots=() if every else tuple(s.robots),
        ),
        table=TableConfig(
            bucket_radius_px=s.bucket_radius_px,
            reservoir_max=s.reservoir_max,
            fit=FitConfig(robust_method=s.robust_method, ransac_thresh_m=s.ransac_thresh_m),
        ),
        footprints={r: Footprint.of(robot_model(m), box) for r, m in s.robot_models.items()},
        default_footprint=Footprint.of(robot_model(s.robot_model), box),
        cameras=() if "all" in s.cameras else tuple(s.cameras),
        max_cameras=s.max_cameras,
    )


def start(ctx: ServiceContext, settings: Settings) -> None:
    """Open the sample file, rebuild the tables, then wire subscriptions, the queryable and the timers."""
    store = SampleStore(settings.db_path, synchronous=settings.synchronous)
    ms = MapStore(store, core_config(settings))
    loaded = ms.load()
    ctx.log.info("%s: %d samples, cameras %s", settings.db_path, loaded, sorted(ms.tables) or "none yet")
    ctx.on_stop(store.close)
    keys = ctx.keys
    sample_pubs: dict[str, object] = {}
    coverage_pubs: dict[str, object] = {}
    batch: list[Message] = []
    seen = Counter(ms.rejections())
    newest_det_ns = [0]
    pose_seen_wall_ns = [ctx.now_ns()]

    def publish_samples(rows: list[SampleRow]) -> None:
        for r in rows:  # already committed: acknowledging is safe
            pub = sample_pubs.get(r.cam_id)
            if pub is None:
                # Acknowledgements must not be dropped under congestion: BLOCK QoS (the "command" kind).
                pub = sample_pubs[r.cam_id] = ctx.publisher(
                    keys.sample(r.cam_id), CorrespondenceSample, kind="command"
                )
            pub.put(
                CorrespondenceSample(
                    stamp_ns=r.stamp_ns,
                    cam_id=r.cam_id,
                    robot_id=r.robot_id,
                    pixel=(r.u, r.v),
                    ground=(r.ground_x, r.ground_y),
                    pose_confidence=r.pose_confidence,
                    blob_confidence=r.blob_confidence,
                    sample_id=r.sample_id,
                )
            )

    def report_rejections() -> None:
        now = ms.rejections()
        for reason, n in (now - seen).items():
            for _ in range(n):  # counted in health; the runtime rate-limits the log lines
                ctx.count_drop("mapstore.ingest", reason)
        seen.clear()
        seen.update(now)

    def drain() -> None:
        msgs = batch[:]
        batch.clear()
        publish_samples(ms.ingest(msgs))
        report_rejections()

    def on_message(msg: Message, _key: str) -> None:
        if isinstance(msg, Detections):
            newest_det_ns[0] = max(newest_det_ns[0], msg.stamp_ns)
        else:
            pose_seen_wall_ns[0] = ctx.now_ns()
        if not batch:
            ctx.call_soon(drain)  # runs after the messages already queued: one commit for all of them
        batch.append(msg)

    cams = ["*"] if "all" in settings.cameras else settings.cameras
    for cam in cams:
        ctx.subscribe(keys.detections(cam), Detections, on_message)
    for robot in ["*"] if "all" in settings.robots else settings.robots:
        ctx.subscribe(keys.pose(robot), PoseEstimate, on_message)
        if settings.use_odometry:
            ctx.subscribe(keys.odom(robot), Odometry, on_message)

    def on_lookup(req: LookupRequest, key: str) -> LookupReply:
        parts = keys.parse(key)
        if len(parts) == 3 and parts[1] != req.cam_id:
            return LookupReply(
                stamp_ns=req.stamp_ns,
                cam_id=req.cam_id,
                direction=req.direction,
                query=req.point,
                known=False,
                reason=f"request for {req.cam_id!r} sent to the key of {parts[1]!r}",
            )
        return ms.lookup(req)

    ctx.queryable(keys.lookup("*"), LookupRequest, on_lookup)

    def publish_coverage() -> None:
        stamp = ctx.now_ns()
        for cam in list(ms.tables):
            cov = ms.coverage(cam, stamp)
            if cov is None:
                continue
            pub = coverage_pubs.get(cam)
            if pub is None:
                pub = coverage_pubs[cam] = ctx.publisher(keys.coverage(cam), Coverage)
            pub.put(cov)

    def housekeeping() -> None:
        # When poses and odometry have stopped (2 s of wall time), sightings waiting for them will not get
        # them: resolve those 1 s (camera time) older than the newest with what there is.
        if ctx.now_ns() - pose_seen_wall_ns[0] > 2_000_000_000:
            publish_samples(ms.flush_older_than(newest_det_ns[0] - 1_000_000_000))
        report_rejections()
        for cam in ms.refit_due():
            t = ms.tables[cam]
            ctx.log.info("refit %s: %d samples, held-out %s", cam, t.samples, t.heldout)

    ctx.every(settings.coverage_period_s, publish_coverage)
    ctx.every(settings.refit_period_s, housekeeping)
