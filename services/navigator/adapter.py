"""The navigator service: `intercept service navigator --id r1 --config FILE` (`map_file`, the site's prior
map, and `model`, the robot's parameter file, are required).

Subscribes the robot's pose, sonar, odometry and e-stop, targets from the configured cameras and their
coverage; asks the mapping store (`map/<cam>/lookup`) to turn each target into a ground point; publishes
`robot/<id>/cmd_vel` (kind "command"), `robot/<id>/nav` and goal events. Lookups are answered later
(`ctx.request`), so a slow mapping store never stalls the control loop.
"""

from __future__ import annotations

from typing import Literal

from pydantic import Field

from schemas.messages import (
    Coverage,
    EStop,
    LookupReply,
    LookupRequest,
    NavigatorState,
    Odometry,
    PoseEstimate,
    Sonar,
    Target,
    VelocityCommand,
)
from schemas.prior_map import load_prior_map
from schemas.robot_model import robot_model
from services.navigator.core import NavigatorConfig, NavigatorCore
from services.runtime import ServiceContext, ServiceSettings
from services.runtime.defaults import default_of

SERVICE = "navigator"


class Settings(ServiceSettings):
    """Navigator settings: the site's map and robot, where targets come from, planning and exploring."""

    robot_id: str | None = Field(default=None, description="the robot's id on the bus; null: the instance id")
    map_file: str = Field(
        description="the site's prior map (YAML, schemas/prior_map.py): a path, relative to the working "
        "directory (no lookup by name)",
        json_schema_extra={"file": "path"},
    )
    model: str = Field(
        description="robot parameter file: a name in deploy/robots (p3dx) or a path",
        json_schema_extra={"file": "robot_model"},
    )
    cameras: list[str] = Field(
        default_factory=lambda: ["*"], description='camera ids whose targets and coverage to take ("*": all)'
    )
    control_rate_hz: float = Field(
        default=10.0, gt=0, le=100, description="control loop rate", json_schema_extra={"unit": "Hz"}
    )
    lookup_timeout_s: float = Field(
        default=1.0,
        gt=0,
        description="how long to wait for the mapping store's answer to a lookup",
        json_schema_extra={"unit": "s"},
    )
    wander: Literal["explore", "random", "off"] = Field(
        default=default_of(NavigatorConfig, "wander"),
        description="without a goal: explore (seek what the cameras' tables lack), a random walk, or stand",
    )
    goal_tolerance_m: float = Field(
        default=default_of(NavigatorConfig, "goal_tolerance_m"),
        gt=0,
        description="a goal is reached within this distance",
        json_schema_extra={"unit": "m"},
    )
    inflation_margin_m: float = Field(
        default=default_of(NavigatorConfig, "inflation_margin_m"),
        ge=0,
        description="planning keeps this far from the map's walls, beyond the robot's radius",
        json_schema_extra={"unit": "m"},
    )
    grid_resolution_m: float = Field(
        default=default_of(NavigatorConfig, "grid_resolution_m"),
        gt=0.01,
        le=0.5,
        description="the planning grid's cell size",
        json_schema_extra={"unit": "m"},
    )
    probe_period_s: float = Field(
        default=2.0,
        gt=0,
        description="ask the tables about visited floor this often",
        json_schema_extra={"unit": "s"},
    )
    probes_per_period: int = Field(default=4, ge=0, description="visited floor points asked about each time")


def core_config(robot_id: str, s: Settings) -> NavigatorConfig:
    """The core's configuration from the settings."""
    return NavigatorConfig(
        robot_id=robot_id,
        wander=s.wander,
        goal_tolerance_m=s.goal_tolerance_m,
        inflation_margin_m=s.inflation_margin_m,
        grid_resolution_m=s.grid_resolution_m,
    )


class Navigator:
    """Worker-thread side: feeds the core, runs the control timer, publishes."""

    def __init__(self, ctx: ServiceContext, settings: Settings) -> None:
        self.ctx = ctx
        self.settings = settings
        self.robot_id = settings.robot_id or ctx.instance_id
        config = core_config(self.robot_id, settings)
        self.core = NavigatorCore(load_prior_map(settings.map_file), robot_model(settings.model), config)
        keys = ctx.keys
        self.cmd_pub = ctx.publisher(keys.cmd_vel(self.robot_id), VelocityCommand, kind="command")
        self.nav_pub = ctx.publisher(keys.nav(self.robot_id), NavigatorState)
        self.cameras: set[str] = set()
        # Sensor time extrapolated by the wall clock since the newest input, for the control timer.
        self._last_stamp_ns = 0
        self._last_wall_ns = 0

    def start(self) -> None:
        """Declare subscriptions and timers."""
        ctx, keys, rid = self.ctx, self.ctx.keys, self.robot_id
        ctx.subscribe(keys.pose(rid), PoseEstimate, lambda m, k: self._input(m, self.core.on_pose))
        ctx.subscribe(keys.sonar(rid), Sonar, lambda m, k: self._input(m, self.core.on_sonar))
        ctx.subscribe(keys.odom(rid), Odometry, lambda m, k: self._input(m, self.core.on_odom))
        for key in keys.estop_listen(rid):
            ctx.subscribe(key, EStop, lambda m, k: self._input(m, self.core.on_estop))
        for cam in self.settings.cameras:
            ctx.subscribe(keys.target(cam), Target, self.on_target)
            ctx.subscribe(keys.coverage(cam), Coverage, self.on_coverage, latest_only=True)
        ctx.every(1.0 / self.settings.control_rate_hz, self.control)
        ctx.every(self.settings.probe_period_s, self.probe_tables)
        ctx.on_stop(self._stop)

    def _input(self, msg, handler) -> None:  # noqa: ANN001 - any message and its core handler
        if msg.stamp_ns >= self._last_stamp_ns:
            self._last_stamp_ns, self._last_wall_ns = msg.stamp_ns, self.ctx.now_ns()
        handler(msg)

    def on_target(self, msg: Target, key: str) -> None:
        """A target: ask the camera's table for its ground point (off the worker thread)."""
        self.cameras.add(msg.cam_id)
        request = self.core.on_target(msg)
        if request is not None:
            self._submit(("target", request, msg))

    def on_coverage(self, msg: Coverage, key: str) -> None:
        """Coverage tells us which cameras have tables worth asking."""
        self.cameras.add(msg.cam_id)

    def probe_tables(self) -> None:
        """Ask each known camera's table about a few visited ground points (exploration prefers the rest)."""
        if not self.cameras or self.settings.probes_per_period == 0:
            return
        stamp = self._now_stamp()
        for xy in self.core.table_probes(self.settings.probes_per_period):
            for cam in sorted(self.cameras):
                request = LookupRequest(stamp_ns=stamp, cam_id=cam, direction="ground_to_pixel", point=xy)
                self._submit(("probe", request, xy))

    def _submit(self, job: tuple[str, LookupRequest, object]) -> None:
        kind, request, what = job
        self.ctx.request(
            self.ctx.keys.lookup(request.cam_id),
            request,
            LookupReply,
            lambda replies, failure: self._on_replies(kind, request, what, replies, failure),
            timeout_s=self.settings.lookup_timeout_s,
        )

    def _on_replies(
        self, kind: str, request: LookupRequest, what: object, replies: list[LookupReply], failure: str
    ) -> None:
        if not replies and not failure:
            failure = (
                f"no mapping store answered for camera {request.cam_id} within "
                f"{self.settings.lookup_timeout_s:.1f} s"
            )
        reply = next((r for r in replies if r.known), replies[0] if replies else None)
        if kind == "target":
            self.core.on_lookup_reply(what, reply, failure=failure)  # type: ignore[arg-type]
        elif reply is not None:
            self.core.on_table_answer(what, reply.known, reply.seen)  # type: ignore[arg-type]

    def _now_stamp(self) -> int:
        if self._last_wall_ns == 0:
            return self.ctx.now_ns()
        return self._last_stamp_ns + max(0, self.ctx.now_ns() - self._last_wall_ns)

    def control(self) -> None:
        """One FSM step: command, state, events."""
        result = self.core.step(self._now_stamp())
        self.cmd_pub.put(result.command)
        self.nav_pub.put(result.state)
        for target, request in result.lookups:
            self._submit(("target", request, target))
        for e in result.events:
            self.ctx.event(
                e.kind,
                e.text,
                severity=e.severity,
                robot_id=self.robot_id,
                cam_id=e.cam_id,
                target_id=e.target_id,
                track_id=e.track_id,
                pixel=e.pixel,
                ground=e.ground,
            )

    def _stop(self) -> None:
        stop = VelocityCommand(stamp_ns=self._now_stamp(), robot_id=self.robot_id, v_mps=0.0, omega_radps=0.0)
        self.cmd_pub.put(stop)


def start(ctx: ServiceContext, settings: Settings) -> None:
    """Start one robot's navigator."""
    Navigator(ctx, settings).start()
