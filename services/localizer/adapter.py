"""The localizer service: `intercept service localizer --id r1 --config FILE` (`map_file`, the site's prior
map, and `model`, the robot's parameter file, are required).

Subscribes `robot/<id>/odom` and `robot/<id>/sonar`, and every robot's `robot/*/pose` (the other robots
are known bodies in the sonar's view: bodies.py); publishes a PoseEstimate on `robot/<id>/pose` after
every filter update and a downsampled ParticleCloud on `robot/<id>/particles` at ~2 Hz; raises
LOCALIZATION_OK / LOCALIZATION_LOST events. All logic is in localizer.py (time from message stamps only).
"""

from __future__ import annotations

import json
from typing import Any, Literal

from pydantic import Field

from schemas.keys import ALL
from schemas.messages import Odometry, ParticleCloud, PoseEstimate, Sonar
from schemas.prior_map import load_prior_map
from schemas.robot_model import robot_model
from services.localizer.localizer import Localizer, Notice
from services.localizer.particle_filter import PROFILES, FilterConfig, profile_config
from services.localizer.raycast import DEFAULT_CACHE_DIR
from services.runtime import ServiceContext, ServiceSettings
from services.runtime.defaults import default_of, overrides_model

SERVICE = "localizer"


def _profiles_value(field: str) -> str:
    """What a filter parameter is in each profile, for the settings' documentation."""
    values = ", ".join(f"{p} {json.dumps(getattr(profile_config(p), field))}" for p in PROFILES)
    return f"the profile's ({values})"


FilterOverrides = overrides_model("FilterOverrides", FilterConfig, _profiles_value)


class Settings(ServiceSettings):
    """Localizer settings: the site's map and robot, the filter profile and its overrides."""

    map_file: str = Field(
        description="the site's prior map (YAML, schemas/prior_map.py): a path, relative to the working "
        "directory (no lookup by name)",
        json_schema_extra={"file": "path"},
    )
    model: str = Field(
        description="robot parameter file: a name in deploy/robots (p3dx) or a path",
        json_schema_extra={"file": "robot_model"},
    )
    robot_id: str | None = Field(default=None, description="the robot's id on the bus; null: the instance id")
    profile: Literal[tuple(PROFILES)] = Field(  # type: ignore[valid-type]
        default="default", description="the filter's named parameter set (particle_filter.PROFILES)"
    )
    overrides: FilterOverrides = Field(  # type: ignore[valid-type]
        default_factory=FilterOverrides, description="filter parameters on top of the profile"
    )
    table_cache_dir: str = Field(
        default=DEFAULT_CACHE_DIR,
        description="where range tables are cached, one file per map and table setting",
    )
    particles_period_s: float = Field(
        default=0.5, gt=0, description="particle cloud publishing period", json_schema_extra={"unit": "s"}
    )
    particles_max: int = Field(
        default=300, ge=1, le=5000, description="particles in a published cloud, the most"
    )
    seed: int = Field(default=default_of(Localizer, "seed"), description="the filter's random seed")


def filter_config(s: Settings) -> FilterConfig:
    """The filter's configuration: the profile, with the overrides given on top."""
    return profile_config(s.profile, **s.overrides.model_dump(exclude_unset=True))


def start(ctx: ServiceContext, settings: Settings) -> None:
    """Wire the localizer to the bus; the range table is loaded (or built, seconds) off the worker thread."""
    robot_id = settings.robot_id or ctx.instance_id
    prior_map = load_prior_map(settings.map_file)
    model = robot_model(settings.model)
    config = filter_config(settings)
    pose_pub = ctx.publisher(ctx.keys.pose(robot_id), PoseEstimate)
    cloud_pub = ctx.publisher(ctx.keys.particles(robot_id), ParticleCloud)
    state: dict[str, Any] = {"loc": None, "stamp_ns": None, "cloud_stamp_ns": None}

    def build() -> Localizer:
        return Localizer(
            prior_map, model, config, robot_id, seed=settings.seed, cache_dir=settings.table_cache_dir
        )

    def failed(exc: Exception) -> None:  # reported as the service's status, not a crash
        ctx.set_status("fault", f"cannot build the localizer on map {prior_map.name!r}: {exc}")

    def ready(loc: Localizer) -> None:
        state["loc"] = loc
        ctx.log.info(
            "localizing %s on map %r (profile %s, %d particles, %s ray casting)",
            robot_id, prior_map.name, settings.profile, config.n_particles, config.caster,
        )  # fmt: skip

    def tell(notices: list[Notice], key: str) -> None:
        for n in notices:
            if n.drop_reason is not None:
                ctx.count_drop(key, n.drop_reason)
            elif n.kind is not None:
                ctx.event(n.kind, f"{robot_id}: {n.text}", severity=n.severity, robot_id=robot_id)

    def usable(robot: str, key: str) -> Localizer | None:
        if robot != robot_id:
            ctx.count_drop(key, f"message for robot {robot!r}, not {robot_id!r}")
            return None
        if state["loc"] is None:
            ctx.count_drop(key, "localizer starting: range table not ready")
        return state["loc"]

    def on_odom(msg: Odometry, key: str) -> None:
        loc = usable(msg.robot_id, key)
        if loc is not None:
            tell(loc.on_odometry(msg), key)

    def on_sonar(msg: Sonar, key: str) -> None:
        loc = usable(msg.robot_id, key)
        if loc is None:
            return
        pose, notices = loc.on_sonar(msg)
        tell(notices, key)
        if pose is not None:
            pose_pub.put(pose)
            state["stamp_ns"] = msg.stamp_ns

    def on_any_pose(msg: PoseEstimate, key: str) -> None:
        if state["loc"] is not None:
            state["loc"].on_other_robot_pose(msg)

    def publish_cloud() -> None:
        stamp = state["stamp_ns"]
        if stamp is not None and stamp != state["cloud_stamp_ns"]:
            cloud_pub.put(state["loc"].particle_cloud(stamp, settings.particles_max))
            state["cloud_stamp_ns"] = stamp

    ctx.subscribe(ctx.keys.odom(robot_id), Odometry, on_odom)
    ctx.subscribe(ctx.keys.sonar(robot_id), Sonar, on_sonar)
    if config.other_robots:
        ctx.subscribe(ctx.keys.pose(ALL), PoseEstimate, on_any_pose)
    ctx.every(settings.particles_period_s, publish_cloud)
    ctx.background(build, ready, failed)
