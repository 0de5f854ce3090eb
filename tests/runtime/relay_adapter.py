"""A minimal service used by the runtime tests: relays velocity commands and frames between two ids.

Run as `intercept service tests.runtime.relay_adapter --id ID` (any module path works as a service).
"""

from __future__ import annotations

from schemas.messages import CameraFrame, VelocityCommand
from services.runtime import ServiceContext, ServiceSettings

SERVICE = "relay"


class Settings(ServiceSettings):
    in_robot: str = "relay-in"
    out_robot: str = "relay-out"
    in_cam: str = "relay-in"
    out_cam: str = "relay-out"


def start(ctx: ServiceContext, settings: Settings) -> None:
    """Relay cmd_vel(in_robot) -> cmd_vel(out_robot) and frame(in_cam) -> frame(out_cam)."""
    cmd_out = ctx.publisher(ctx.keys.cmd_vel(settings.out_robot), VelocityCommand, kind="command")
    ctx.subscribe(ctx.keys.cmd_vel(settings.in_robot), VelocityCommand, lambda msg, _key: cmd_out.put(msg))
    frame_out = ctx.publisher(ctx.keys.frame(settings.out_cam), CameraFrame, kind="frame")
    ctx.subscribe(
        ctx.keys.frame(settings.in_cam), CameraFrame, lambda msg, _key: frame_out.put(msg), latest_only=True
    )
