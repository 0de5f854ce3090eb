"""Who can join a mutual-TLS router: only holders of a certificate from the deployment's CA."""

from __future__ import annotations

import json
import time

import pytest
import zenoh

from schemas.messages import LookupReply, LookupRequest
from services.deploy.certs import make_certs
from services.runtime import Bus
from services.runtime.bus import reply
from tests.support import wait_for


def _open(endpoint: str, tls: dict | None) -> zenoh.Session:
    cfg = zenoh.Config()
    for key, value in (
        ("mode", "client"),
        ("connect/endpoints", [endpoint]),
        ("scouting/multicast/enabled", False),
        ("scouting/gossip/enabled", False),
    ):
        cfg.insert_json5(key, json.dumps(value))
    if tls is not None:
        cfg.insert_json5("transport/link/tls", json.dumps(tls))
    return zenoh.open(cfg)


def test_client_without_a_certificate_cannot_connect(secure_router) -> None:
    # It trusts the router's CA, so only the missing client certificate (mutual TLS) stops it.
    with pytest.raises(zenoh.ZError):
        _open(secure_router.endpoint, {"root_ca_certificate": str(secure_router.tls_dir / "ca.crt")})


def test_client_with_a_certificate_from_another_ca_cannot_connect(secure_router, tmp_path) -> None:
    make_certs(tmp_path, "rogue-ca", ["navigator-r1"], {})
    tls = {
        "root_ca_certificate": str(secure_router.tls_dir / "ca.crt"),
        "connect_certificate": str(tmp_path / "navigator-r1.crt"),
        "connect_private_key": str(tmp_path / "navigator-r1.key"),
        "enable_mtls": True,
    }
    with pytest.raises(zenoh.ZError):
        _open(secure_router.endpoint, tls)


def test_plain_tcp_client_cannot_connect_to_the_tls_port(secure_router) -> None:
    with pytest.raises(zenoh.ZError):
        _open(f"tcp/127.0.0.1:{secure_router.port}", None)


def test_a_valid_certificate_connects(secure_router) -> None:
    bus = Bus(secure_router.bus_config("console-main"), open_timeout_s=5.0)
    try:
        assert bus.session.info.routers_zid(), "connected but no router in session info"
    finally:
        bus.close()


def test_navigator_queries_the_mapping_store_but_a_camera_gets_no_answer(session) -> None:
    mapstore: Bus = session("mapstore-main")

    def on_query(query: zenoh.Query) -> None:
        request = LookupRequest.decode(query.payload.to_bytes())
        answer = LookupReply(
            stamp_ns=request.stamp_ns,
            cam_id=request.cam_id,
            direction=request.direction,
            query=request.point,
            known=False,
            reason="empty table",
        )
        reply(query, answer)

    mapstore.queryable_raw(mapstore.keys.lookup("*"), on_query)
    navigator, camera = session("navigator-r1"), session("camera-cam0")
    request = LookupRequest(stamp_ns=1, cam_id="cam0", direction="pixel_to_ground", point=(1.0, 2.0))
    key = navigator.keys.lookup("cam0")
    wait_for(
        lambda: navigator.get(key, request, LookupReply, timeout_s=0.5), 10.0, "the navigator's lookup reply"
    )
    assert camera.get(key, request, LookupReply, timeout_s=0.5) == [], "a camera's lookup was answered"


def test_console_sees_every_service_alive_but_a_camera_sees_none(session) -> None:
    localizer: Bus = session("localizer-r1")
    localizer.declare_alive(localizer.keys.alive("localizer", "r1"))
    console, camera = session("console-main"), session("camera-cam0")
    pattern = console.keys.alive("*", "*")
    wait_for(lambda: console.alive(pattern, timeout_s=0.5), 10.0, "the localizer's liveliness at the console")
    time.sleep(0.2)
    assert camera.alive(pattern, timeout_s=0.5) == [], "a camera listed other services' liveliness"
