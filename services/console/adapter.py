"""Console service: `intercept service console --id main [--config FILE]`.

Listens to every camera, robot, event and health key, keeps the latest in a `ConsoleState`, serves the
operator's page on `host:port` (127.0.0.1 by default), and publishes the operator's targets and e-stops.
"""

from __future__ import annotations

import threading
import uuid
from pathlib import Path

import uvicorn
from pydantic import Field

from schemas.messages import (
    CameraFrame,
    CorrespondenceSample,
    Coverage,
    Detections,
    EStop,
    Event,
    Health,
    LookupReply,
    LookupRequest,
    NavigatorState,
    ParticleCloud,
    PoseEstimate,
    Target,
    TargetSource,
)
from schemas.prior_map import load_prior_map
from services.console.state import ConsoleState
from services.console.web import Actions, create_app
from services.runtime import ServiceContext, ServiceSettings, TypedPublisher
from services.runtime.defaults import default_of

SERVICE = "console"


class Settings(ServiceSettings):
    """Console settings: where the operator's page is served, the map it draws."""

    host: str = Field(default="127.0.0.1", description="address to serve the page on")
    port: int = Field(
        default=8080, ge=0, le=65535, description="TCP port of the page; 0 picks a free one (logged)"
    )
    map_file: Path | None = Field(
        default=None,
        description="the site's prior map to draw (YAML, schemas/prior_map.py): a path, relative to the "
        "working directory; null: no map",
        json_schema_extra={"file": "path"},
    )
    jpeg_quality: int = Field(
        default=default_of(ConsoleState, "jpeg_quality"),
        ge=10,
        le=100,
        description="JPEG quality of the page's video, for cameras that publish raw frames",
    )
    projection_period_s: float = Field(
        default=0.5,
        gt=0,
        description="how often to ask the tables where each robot appears",
        json_schema_extra={"unit": "s"},
    )
    event_log: int = Field(
        default=default_of(ConsoleState, "event_log"), ge=10, description="events kept for the page, the most"
    )


class _Publishers:
    """Per-key publishers made on first use, from any thread."""

    def __init__(self, ctx: ServiceContext):
        self._ctx = ctx
        self._lock = threading.Lock()
        self._pubs: dict[str, TypedPublisher] = {}

    def put(self, key: str, message: Target | EStop) -> None:
        with self._lock:
            pub = self._pubs.get(key)
            if pub is None:
                pub = self._pubs[key] = self._ctx.publisher(key, type(message), kind="command")
        pub.put(message)


def start(ctx: ServiceContext, settings: Settings) -> None:
    """Subscribe to everything the page shows, start the web server, publish what the operator does."""
    state = ConsoleState(settings.jpeg_quality, settings.event_log)
    k = ctx.keys
    ctx.subscribe(k.frame("*"), CameraFrame, lambda m, _k: state.on_frame(m), latest_only=True)
    ctx.subscribe(k.detections("*"), Detections, lambda m, _k: state.on_detections(m), latest_only=True)
    ctx.subscribe(k.coverage("*"), Coverage, lambda m, _k: state.on_coverage(m))
    ctx.subscribe(k.sample("*"), CorrespondenceSample, lambda m, _k: state.on_sample(m))
    ctx.subscribe(k.pose("*"), PoseEstimate, lambda m, _k: state.on_pose(m), latest_only=True)
    ctx.subscribe(k.particles("*"), ParticleCloud, lambda m, _k: state.on_particles(m), latest_only=True)
    ctx.subscribe(k.nav("*"), NavigatorState, lambda m, _k: state.on_nav(m), latest_only=True)
    ctx.subscribe(k.health("*", "*"), Health, lambda m, _k: state.on_health(m))
    ctx.subscribe(k.event("*"), Event, lambda m, _k: state.on_event(m))

    def on_alive(key: str, alive: bool) -> None:
        service, instance = k.parse(key)[1:3]
        state.on_alive(service, instance, alive)

    ctx.bus.watch_alive(k.alive("*", "*"), on_alive)

    def project_robots() -> None:
        """Ask each camera's table where each robot's estimate appears (the overlay's robot marker)."""
        for robot_id, pose in list(state.poses.items()):
            for cam_id in list(state.cameras):
                request = LookupRequest(
                    stamp_ns=pose.stamp_ns,
                    cam_id=cam_id,
                    direction="ground_to_pixel",
                    point=(pose.x_m, pose.y_m),
                )
                for reply in ctx.get(k.lookup(cam_id), request, LookupReply, timeout_s=0.3):
                    state.on_robot_pixel(robot_id, reply)

    ctx.every(settings.projection_period_s, project_robots)

    pubs = _Publishers(ctx)

    def send_target(cam_id: str, u: float, v: float, robot_id: str | None) -> Target:
        target = Target(
            stamp_ns=ctx.now_ns(),
            target_id=uuid.uuid4().hex[:12],
            cam_id=cam_id,
            pixel=(u, v),
            source=TargetSource.OPERATOR,
            robot_id=robot_id,
        )
        pubs.put(k.target(cam_id), target)
        ctx.log.info("operator target %s: %s pixel (%.1f, %.1f)", target.target_id, cam_id, u, v)
        return target

    def cancel_target(target_id: str, cam_id: str) -> Target:
        target = Target(
            stamp_ns=ctx.now_ns(),
            target_id=target_id,
            cam_id=cam_id,
            pixel=(0.0, 0.0),
            source=TargetSource.OPERATOR,
            cancel=True,
        )
        pubs.put(k.target(cam_id), target)
        return target

    def send_estop(engaged: bool, robot_id: str) -> EStop:
        msg = EStop(stamp_ns=ctx.now_ns(), robot_id=robot_id, engaged=engaged, source="console")
        pubs.put(k.estop(robot_id), msg)
        ctx.log.warning("operator e-stop %s for %s", "ENGAGED" if engaged else "cleared", robot_id)
        return msg

    prior_map = load_prior_map(settings.map_file) if settings.map_file else None
    app = create_app(state, Actions(send_target, cancel_target, send_estop), prior_map)
    server = uvicorn.Server(
        uvicorn.Config(app, host=settings.host, port=settings.port, log_level="warning", access_log=False)
    )

    def serve() -> None:
        server.run()

    thread = threading.Thread(target=serve, name="console-web", daemon=True)
    thread.start()

    def announce() -> None:
        if server.started and not getattr(announce, "done", False):
            announce.done = True  # type: ignore[attr-defined]
            port = server.servers[0].sockets[0].getsockname()[1] if server.servers else settings.port
            ctx.log.info("console at http://%s:%d/", settings.host, port)
            ctx.set_status("ok", f"http://{settings.host}:{port}/")

    ctx.every(0.2, announce)

    def stop_server() -> None:
        server.should_exit = True
        thread.join(timeout=3)

    ctx.on_stop(stop_server)
