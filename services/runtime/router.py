"""`intercept router`: a zenoh router in router mode, run from Python."""

from __future__ import annotations

import json
import logging
import sys
from pathlib import Path

import zenoh

from services.runtime.config import DEPLOY_DIR
from services.runtime.security import InsecureError, check_router_config, insecure_from_env
from services.runtime.signals import StopSignals

DEFAULT_ROUTER_CONFIG = DEPLOY_DIR / "zenoh" / "router.json5"
log = logging.getLogger("intercept.router")


def router_config(config_path: Path | None = None, listen: list[str] | None = None) -> zenoh.Config:
    """The router's zenoh config: the JSON5 file, with `listen` overriding its endpoints; scouting off."""
    cfg = zenoh.Config.from_file(str(config_path or DEFAULT_ROUTER_CONFIG))
    cfg.insert_json5("mode", '"router"')
    if listen:
        cfg.insert_json5("listen/endpoints", json.dumps(listen))
    cfg.insert_json5("scouting/multicast/enabled", "false")
    cfg.insert_json5("scouting/gossip/enabled", "false")
    return cfg


def run_router(config_path: Path | None = None, listen: list[str] | None = None) -> int:
    """Run the router until SIGINT/SIGTERM."""
    cfg = router_config(config_path, listen)
    try:
        check_router_config(cfg, insecure_from_env())
    except InsecureError as exc:
        log.error("%s", exc)
        print(f"intercept router: {exc}", file=sys.stderr, flush=True)
        return 2
    stop = StopSignals()  # before opening: a signal while the router starts ends it once started
    try:
        session = zenoh.open(cfg)
        endpoints = json.loads(cfg.get_json("listen/endpoints") or "[]")
        log.info("zenoh router %s listening on %s", session.zid(), ", ".join(endpoints))
        print(f"router listening on {', '.join(endpoints)}", flush=True)
        stop.wait()
        session.close()
    finally:
        stop.close()
    return 0
