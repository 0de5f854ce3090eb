"""A bus observer for the multi-host test, run inside a network namespace: prints one line per sample
(`<kind> <key>`) of camera frames and robot odometry, as the identity given (the recorder reads both)."""

from __future__ import annotations

import argparse
import sys
import threading
from pathlib import Path

from services.runtime import Bus, BusConfig


def main(argv: list[str] | None = None) -> int:
    """Print `frame <key>` / `odom <key>` for each sample until stdin closes."""
    p = argparse.ArgumentParser()
    p.add_argument("--connect", required=True)
    p.add_argument("--tls-dir", type=Path, required=True)
    p.add_argument("--identity", default="recorder-main")
    args = p.parse_args(argv)
    bus = Bus(BusConfig(zenoh_connect=[args.connect], tls_dir=args.tls_dir, identity=args.identity))
    lock = threading.Lock()

    def printer(kind: str):
        def on_raw(key: str, _payload: bytes) -> None:
            with lock:
                print(kind, key, flush=True)

        return on_raw

    bus.subscribe_raw(bus.keys.frame("*"), printer("frame"))
    bus.subscribe_raw(bus.keys.odom("*"), printer("odom"))
    print("ready", flush=True)
    sys.stdin.read()  # the test closes stdin (or kills us) to stop
    bus.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
