"""The console's web app (Starlette): the page, live video as MJPEG, state as JSON, and the operator's actions.

GET  /                         the operator's page (static/index.html; no build step, no external assets)
GET  /video/<cam>.mjpg         live video of a camera (multipart/x-mixed-replace)
GET  /api/state                cameras, detections, coverage, poses, particles, navigators, health, events
GET  /api/map                  the prior map (segments and bounds), if the console has one
POST /api/target               {"cam_id", "u", "v", "robot_id"?} -> publishes a Target, returns it
POST /api/cancel               {"target_id", "cam_id"} -> publishes a cancelling Target
POST /api/estop                {"engaged": bool, "robot_id"?: "*"} -> publishes an EStop
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

from starlette.applications import Starlette
from starlette.requests import Request
from starlette.responses import FileResponse, JSONResponse, Response, StreamingResponse
from starlette.routing import Mount, Route
from starlette.staticfiles import StaticFiles

from schemas.messages import EStop, Target
from schemas.prior_map import PriorMap
from services.console.state import ConsoleState

STATIC_DIR = Path(__file__).resolve().parent / "static"
BOUNDARY = "interceptframe"


@dataclass
class Actions:
    """What the page can make happen on the bus (the adapter supplies these)."""

    send_target: Callable[[str, float, float, str | None], Target]
    cancel_target: Callable[[str, str], Target]
    send_estop: Callable[[bool, str], EStop]


def create_app(state: ConsoleState, actions: Actions, prior_map: PriorMap | None = None) -> Starlette:
    """The console app over a state and a set of actions."""

    async def index(_request: Request) -> Response:
        return FileResponse(STATIC_DIR / "index.html")

    def video(request: Request) -> Response:
        cam_id = request.path_params["cam"]
        if cam_id not in state.cameras:
            return JSONResponse({"error": f"no camera {cam_id!r}"}, status_code=404)

        def frames() -> Iterator[bytes]:
            seq = -1
            while True:
                got = state.latest_jpeg(cam_id, seq, timeout_s=1.0)
                if got is None:
                    continue
                seq, jpeg = got
                yield (
                    f"--{BOUNDARY}\r\nContent-Type: image/jpeg\r\nContent-Length: {len(jpeg)}\r\n\r\n".encode()
                    + jpeg
                    + b"\r\n"
                )

        return StreamingResponse(
            frames(),
            media_type=f"multipart/x-mixed-replace; boundary={BOUNDARY}",
            headers={"Cache-Control": "no-store"},
        )

    async def api_state(_request: Request) -> Response:
        return JSONResponse(state.snapshot(), headers={"Cache-Control": "no-store"})

    async def api_map(_request: Request) -> Response:
        if prior_map is None:
            return JSONResponse({"error": "the console was started without a prior map"}, status_code=404)
        return JSONResponse(
            {"name": prior_map.name, "bounds": prior_map.bounds(), "segments": prior_map.segments().tolist()}
        )

    async def api_target(request: Request) -> Response:
        body = await _json_body(request)
        if isinstance(body, Response):
            return body
        try:
            cam_id = str(body["cam_id"])
            u, v = float(body["u"]), float(body["v"])
            robot_id = body.get("robot_id") or None
        except (KeyError, TypeError, ValueError):
            return JSONResponse({"error": "need cam_id, u, v"}, status_code=400)
        view = state.cameras.get(cam_id)
        if view is None:
            return JSONResponse({"error": f"no camera {cam_id!r}"}, status_code=404)
        if not (math.isfinite(u) and math.isfinite(v)) or not (
            -0.5 <= u <= view.width - 0.5 and -0.5 <= v <= view.height - 0.5
        ):
            return JSONResponse(
                {"error": f"pixel ({u}, {v}) is outside the {view.width}x{view.height} image"}, 400
            )
        try:
            target = actions.send_target(cam_id, u, v, robot_id)
        except ValueError as exc:
            return JSONResponse({"error": str(exc)}, status_code=400)
        return JSONResponse(target.model_dump(mode="json"))

    async def api_cancel(request: Request) -> Response:
        body = await _json_body(request)
        if isinstance(body, Response):
            return body
        try:
            target = actions.cancel_target(str(body["target_id"]), str(body["cam_id"]))
        except (KeyError, ValueError) as exc:
            return JSONResponse({"error": f"need target_id and cam_id ({exc})"}, status_code=400)
        return JSONResponse(target.model_dump(mode="json"))

    async def api_estop(request: Request) -> Response:
        body = await _json_body(request)
        if isinstance(body, Response):
            return body
        try:
            msg = actions.send_estop(bool(body.get("engaged", True)), str(body.get("robot_id") or "*"))
        except ValueError as exc:
            return JSONResponse({"error": str(exc)}, status_code=400)
        return JSONResponse(msg.model_dump(mode="json"))

    return Starlette(
        routes=[
            Route("/", index),
            Route("/video/{cam}.mjpg", video),
            Route("/api/state", api_state),
            Route("/api/map", api_map),
            Route("/api/target", api_target, methods=["POST"]),
            Route("/api/cancel", api_cancel, methods=["POST"]),
            Route("/api/estop", api_estop, methods=["POST"]),
            Mount("/static", StaticFiles(directory=STATIC_DIR), name="static"),
        ]
    )


async def _json_body(request: Request) -> dict | Response:
    try:
        body = await request.json()
    except ValueError:
        return JSONResponse({"error": "body must be JSON"}, status_code=400)
    if not isinstance(body, dict):
        return JSONResponse({"error": "body must be a JSON object"}, status_code=400)
    return body
