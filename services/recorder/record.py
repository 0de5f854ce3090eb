"""`intercept record`: record bus traffic to MCAP until Ctrl-C or `--duration`.

intercept record [--keys EXPR ...] [--out DIR] [--split-mb N] [--split-s S] [--duration S] [--attach FILE ...]
"""

from __future__ import annotations

import argparse
import importlib.metadata
import json
import os
import platform
import re
import signal
import sys
import threading
import time
from pathlib import Path

from schemas.keys import Keys
from services.recorder.capture import Capture
from services.recorder.playback import KeyFilter
from services.recorder.recording import Attachment, Recording, RecordingOptions
from services.runtime import Bus, BusConfig
from services.runtime.errors import CommandParser, UserError, positive_float, zenoh_reason

DEFAULT_OUT_DIR = Path("var/recordings")
STATUS_PERIOD_S = 10.0


def _version(dist: str) -> str:
    try:
        return importlib.metadata.version(dist)
    except importlib.metadata.PackageNotFoundError:
        return "unknown"


def environment_metadata(prefix: str, key_exprs: list[str]) -> dict[str, str]:
    """Metadata stored in every part: versions, bus prefix, what was subscribed, where and when."""
    return {
        "intercept_version": _version("intercept"),
        "zenoh_version": _version("eclipse-zenoh"),
        "mcap_version": _version("mcap"),
        "python_version": platform.python_version(),
        "platform": platform.platform(),
        "host": platform.node(),
        "prefix": prefix,
        "key_exprs": ",".join(key_exprs),
        "started_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
    }


def safe_name(name: str) -> str:
    """A deployment name usable in file names."""
    return re.sub(r"[^A-Za-z0-9_\-]+", "-", name).strip("-") or "intercept"


def build_capture(
    keys: Keys,
    key_exprs: list[str],
    out_dir: Path,
    *,
    deployment: str = "intercept",
    split_mb: float | None = None,
    split_s: float | None = None,
    attach: list[str] | tuple[str, ...] = (),
    views: bool = True,
    on_drop=None,  # noqa: ANN001 - Callable[[str, str], None] | None
) -> Capture:
    """A `Capture` over a `Recording` with these options (attachments are read now)."""
    options = RecordingOptions(
        out_dir=out_dir,
        deployment=safe_name(deployment),
        split_bytes=int(split_mb * 1e6) if split_mb else None,
        split_ns=int(split_s * 1e9) if split_s else None,
        views=views,
        metadata=environment_metadata(keys.prefix, key_exprs),
        attachments=tuple(Attachment.from_file(p) for p in attach),
    )
    return Capture(Recording(options, keys), on_drop=on_drop)


def _parser() -> argparse.ArgumentParser:
    p = CommandParser(prog="intercept record", description="Record bus traffic to MCAP files.")
    p.add_argument("--keys", nargs="+", default=None, metavar="EXPR", help="key expressions (default: all)")
    p.add_argument("--out", type=Path, default=DEFAULT_OUT_DIR, help=f"output directory ({DEFAULT_OUT_DIR})")
    p.add_argument(
        "--split-mb", type=positive_float, default=None, help="start a new file after N MB on disk"
    )
    p.add_argument("--split-s", type=positive_float, default=None, help="start a new file after S seconds")
    p.add_argument(
        "--duration", type=positive_float, default=None, help="stop after S seconds (default: Ctrl-C)"
    )
    p.add_argument(
        "--attach", nargs="+", default=[], metavar="FILE", help="files to attach (map, robot params)"
    )
    p.add_argument("--deployment", default=os.environ.get("INTERCEPT_DEPLOYMENT", "intercept"))
    p.add_argument("--no-views", action="store_true", help="skip the Foxglove image/pose channels")
    p.add_argument("--json", action="store_true", help="print the summary as one JSON object on stdout")
    return p


def main(argv: list[str]) -> int:
    """Run `intercept record`; raises UserError for a bad option or no router."""
    args = _parser().parse_args(argv)
    for path in args.attach:
        if not Path(path).is_file():
            raise UserError(f"--attach {path}: no such file: check the path")
    try:
        KeyFilter(args.keys)  # validates the expressions
    except Exception as exc:  # noqa: BLE001 - zenoh.ZError: report it, do not trace back
        raise UserError(f"--keys: {zenoh_reason(exc)}") from None
    bus = Bus(BusConfig.from_env())  # BusError: no router
    key_exprs = args.keys or [bus.keys.everything()]
    capture = build_capture(
        bus.keys,
        key_exprs,
        args.out,
        deployment=args.deployment,
        split_mb=args.split_mb,
        split_s=args.split_s,
        attach=args.attach,
        views=not args.no_views,
    )
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    capture.start()
    try:
        for expr in key_exprs:
            bus.subscribe_raw(expr, capture.offer)
        # Declared after the subscriptions: once it is visible, the router routes our keys to us.
        bus.declare_alive(bus.keys.alive("recorder", f"record-{os.getpid()}"))
        print(f"recording {', '.join(key_exprs)} to {args.out}/", file=sys.stderr, flush=True)
        started = time.monotonic()
        next_status = started + STATUS_PERIOD_S
        while not stop.is_set():
            now = time.monotonic()
            if args.duration is not None and now - started >= args.duration:
                break
            if now >= next_status:
                next_status += STATUS_PERIOD_S
                _status_line(capture)
            stop.wait(0.05)
    finally:
        bus.close()
        files = capture.close()
    summary = capture.summary()
    print(
        f"recorded {summary['recorded']} messages ({summary['payload_mb']} MB) into {len(files)} file(s); "
        f"dropped {summary['dropped']} {summary['dropped_by_reason'] or ''}".rstrip(),
        file=sys.stderr,
    )
    for f in files:
        print(f"  {f}", file=sys.stderr)
    if args.json:
        print(json.dumps(summary))
    return 0


def _status_line(capture: Capture) -> None:
    stats = capture.recording.stats
    print(
        f"recording: {stats.messages} msgs, {stats.payload_bytes / 1e6:.1f} MB, "
        f"queued {capture.queued_bytes() / 1e6:.1f} MB, dropped {sum(capture.dropped().values())}",
        file=sys.stderr,
        flush=True,
    )
