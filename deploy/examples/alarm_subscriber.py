#!/usr/bin/env python3
"""An external alarm system on the intercept bus, with nothing but zenoh-python and JSON.

It subscribes to every event (`<prefix>/event/*`; schema schemas/json/Event.v1.json), prints each as one JSON
line, and with --dispatch answers an `intruder_seen` event that names a camera pixel by sending a robot there:
a Target (schemas/json/Target.v1.json, source "alarm") on `<prefix>/target/<cam>`. The router accepts that
only from an alarm, console or operator identity: run it with the alarm's own certificate.

    python3 deploy/examples/alarm_subscriber.py --connect tls/10.0.0.2:7447 \\
        --tls-dir /etc/intercept/tls --identity alarm-siren1 --dispatch

Without --tls-dir it connects in plain TCP, which the bus allows only on loopback.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import sys
import threading
import time

import zenoh

# The key layout (mirrors schemas/keys.py; tests/deploy checks that they agree).
EVENT_KEYS = "{prefix}/event/*"
TARGET_KEY = "{prefix}/target/{cam}"


def zenoh_config(connect: str, tls_dir: str | None, identity: str | None) -> zenoh.Config:
    """A client config: one endpoint, scouting off, mutual TLS with `identity`'s certificate."""
    cfg = zenoh.Config()
    for key, value in (
        ("mode", "client"),
        ("connect/endpoints", [connect]),
        ("scouting/multicast/enabled", False),
        ("scouting/gossip/enabled", False),
    ):
        cfg.insert_json5(key, json.dumps(value))
    if tls_dir:
        tls = {
            "root_ca_certificate": f"{tls_dir}/ca.crt",
            "connect_certificate": f"{tls_dir}/{identity}.crt",
            "connect_private_key": f"{tls_dir}/{identity}.key",
            "enable_mtls": True,
            "verify_name_on_connect": True,
        }
        cfg.insert_json5("transport/link/tls", json.dumps(tls))
    return cfg


def target_for(event: dict) -> dict | None:
    """The Target an alarm sends for an intruder event that names a camera pixel (else None)."""
    if event.get("kind") != "intruder_seen" or not event.get("cam_id") or not event.get("pixel"):
        return None
    return {
        "type": "intercept.Target/1",
        "stamp_ns": time.time_ns(),
        "target_id": f"alarm-{event['stamp_ns']}",
        "cam_id": event["cam_id"],
        "pixel": event["pixel"],
        "source": "alarm",
        "track_id": event.get("track_id"),
    }


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--connect", default="tcp/127.0.0.1:7447", help="the router, e.g. tls/10.0.0.2:7447")
    p.add_argument("--tls-dir", default=None, help="directory with ca.crt and <identity>.crt/.key")
    p.add_argument("--identity", default="alarm-siren1", help="this alarm's certificate name")
    p.add_argument("--prefix", default="intercept", help="the bus key prefix")
    p.add_argument("--dispatch", action="store_true", help="send a robot to each intruder")
    p.add_argument("--count", type=int, default=0, help="stop after N events (0: run until Ctrl-C)")
    p.add_argument("--timeout", type=float, default=0.0, help="stop after this many seconds (0: never)")
    args = p.parse_args(argv)

    session = zenoh.open(zenoh_config(args.connect, args.tls_dir, args.identity))
    done = threading.Event()
    seen = 0
    lock = threading.Lock()

    def on_sample(sample: zenoh.Sample) -> None:
        nonlocal seen
        try:
            event = json.loads(sample.payload.to_bytes())
            if not isinstance(event, dict) or event.get("type") != "intercept.Event/1":
                raise ValueError("not an intercept.Event/1")
        except ValueError as exc:  # bad input never crashes the subscriber: one line, then on
            print(f"dropped {sample.key_expr}: {exc}", file=sys.stderr, flush=True)
            return
        print(json.dumps(event), flush=True)
        target = target_for(event) if args.dispatch else None
        if target is not None:
            key = TARGET_KEY.format(prefix=args.prefix, cam=target["cam_id"])
            session.put(key, json.dumps(target), congestion_control=zenoh.CongestionControl.BLOCK)
            print(json.dumps({"sent_target": target, "key": key}), flush=True)
        with lock:
            seen += 1
            if args.count and seen >= args.count:
                done.set()

    session.declare_subscriber(EVENT_KEYS.format(prefix=args.prefix), on_sample)
    print(
        f"listening on {EVENT_KEYS.format(prefix=args.prefix)} as {args.identity}",
        file=sys.stderr,
        flush=True,
    )
    with contextlib.suppress(KeyboardInterrupt):
        done.wait(args.timeout if args.timeout > 0 else None)
    time.sleep(0.2)  # let a last target leave before the session closes
    session.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
