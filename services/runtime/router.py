"""`intercept router`: a zenoh router in router mode, run from Python."""

from __future__ import annotations

import json
import logging
from pathlib import Path

import zenoh

from services.runtime.config import DEPLOY_DIR
from services.runtime.errors import UserError, zenoh_reason
from services.runtime.security import insecure_from_env, router_modes
from services.runtime.signals import StopSignals

DEFAULT_ROUTER_CONFIG = DEPLOY_DIR / "zenoh" / "router.json5"
log = logging.getLogger("intercept.router")


def router_config(config_path: Path | None = None, listen: list[str] | None = None) -> zenoh.Config:
    """The router's zenoh config: the JSON5 file, with `listen` overriding its endpoints; scouting off.
    Raises UserError for a config file that cannot be read or a listen endpoint zenoh refuses."""
    path = config_path or DEFAULT_ROUTER_CONFIG
    try:
        cfg = zenoh.Config.from_file(str(path))
    except zenoh.ZError as exc:
        raise UserError(f"--config {path}: {zenoh_reason(exc)}: give a zenoh JSON5 router config") from None
    cfg.insert_json5("mode", '"router"')
    if listen:
        try:
            cfg.insert_json5("listen/endpoints", json.dumps(listen))
        except zenoh.ZError as exc:
            raise UserError(f"--listen {' '.join(listen)}: {zenoh_reason(exc)}") from None
    cfg.insert_json5("scouting/multicast/enabled", "false")
    cfg.insert_json5("scouting/gossip/enabled", "false")
    return cfg


def run_router(config_path: Path | None = None, listen: list[str] | None = None) -> int:
    """Run the router until SIGINT/SIGTERM; raises UserError (InsecureError) for a config it must not or
    cannot run."""
    cfg = router_config(config_path, listen)
    modes = router_modes(cfg, insecure_from_env())  # InsecureError: a user error, one line
    stop = StopSignals()  # before opening: a signal while the router starts ends it once started
    try:
        endpoints = json.loads(cfg.get_json("listen/endpoints") or "[]")
        try:
            session = zenoh.open(cfg)
        except zenoh.ZError as exc:  # a port in use, an address not on this host
            raise UserError(
                f"cannot listen on {', '.join(endpoints)}: {zenoh_reason(exc)}: stop what holds the port "
                "or give another with --listen"
            ) from None
        for level, line in modes:  # said once it runs: a router that cannot start says only why
            log.log(level, line)
        log.info("zenoh router %s listening on %s", session.zid(), ", ".join(endpoints))
        print(f"router listening on {', '.join(endpoints)}", flush=True)
        stop.wait()
        session.close()
    finally:
        stop.close()
    return 0
