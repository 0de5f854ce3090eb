"""`intercept bench recorder [--json]`: how fast the recorder writes deployment-like traffic to MCAP.

Ours: `Recording.write` for every message (identify + validate, bus channel, Foxglove views, zstd chunks).
Peer: the plain `mcap` writer with the same chunking and compression, writing the same payloads to one channel
per key with no validation and no views: the floor our layer adds to. Both run in this process on a temp file.
`deployment_*` is what a 4-camera, 2-robot deployment produces; `headroom` = ours / deployment.
"""

from __future__ import annotations

import json
import sys
import tempfile
import time
from pathlib import Path

from mcap.writer import CompressionType, Writer

from schemas.keys import Keys
from services.recorder.recording import CHUNK_BYTES, Recording, RecordingOptions
from services.recorder.traffic import schedule
from services.runtime.errors import CommandParser, positive_float, positive_int


def _ours(items: list[tuple[str, bytes, int]], out: Path, views: bool) -> float:
    rec = Recording(RecordingOptions(out_dir=out, views=views), Keys())
    t = time.perf_counter()
    for key, payload, receive_ns in items:
        reason = rec.write(key, payload, receive_ns)
        if reason is not None:
            raise RuntimeError(f"bench traffic was dropped: {reason}")
    rec.close()
    return time.perf_counter() - t


def _peer(items: list[tuple[str, bytes, int]], out: Path) -> float:
    t = time.perf_counter()
    with open(out / "peer.mcap", "wb") as f:
        writer = Writer(f, chunk_size=CHUNK_BYTES, compression=CompressionType.ZSTD)
        writer.start()
        channels: dict[str, int] = {}
        schema = writer.register_schema("bytes", "", b"")
        for key, payload, receive_ns in items:
            cid = channels.get(key)
            if cid is None:
                cid = channels[key] = writer.register_channel(key, "x-bytes", schema)
            writer.add_message(cid, receive_ns, payload, receive_ns)
        writer.finish()
    return time.perf_counter() - t


def main(argv: list[str]) -> int:
    """Run the recorder bench."""
    p = CommandParser(prog="intercept bench recorder", description=__doc__.splitlines()[0])
    p.add_argument(
        "--seconds", type=positive_float, default=10.0, help="seconds of deployment traffic to write"
    )
    p.add_argument("--cams", type=positive_int, default=4)
    p.add_argument("--robots", type=positive_int, default=2)
    p.add_argument("--json", action="store_true", help="print one JSON object")
    args = p.parse_args(argv)
    sched = schedule(Keys(), args.seconds, 1_700_000_000_000_000_000, cams=args.cams, robots=args.robots)
    items = [(s.key, s.message.encode(), 1_700_000_000_000_000_000 + s.offset_ns) for s in sched]
    n = len(items)
    mb = sum(len(p) for _k, p, _t in items) / 1e6
    with tempfile.TemporaryDirectory(prefix="intercept-bench-recorder-") as tmp:
        out = Path(tmp)
        ours_s = _ours(items, out / "ours", views=True)
        size_mb = sum(f.stat().st_size for f in (out / "ours").glob("*.mcap")) / 1e6
        no_views_s = _ours(items, out / "ours-no-views", views=False)
        peer_s = _peer(items, out)
    result = {
        "record_msgs_per_s": round(n / ours_s, 1),
        "record_mb_per_s": round(mb / ours_s, 2),
        "record_no_views_msgs_per_s": round(n / no_views_s, 1),
        "record_no_views_mb_per_s": round(mb / no_views_s, 2),
        "peer": "mcap.writer.Writer (python mcap 1.6, zstd, same chunk size), raw payloads, no validation or views",
        "peer_msgs_per_s": round(n / peer_s, 1),
        "peer_mb_per_s": round(mb / peer_s, 2),
        "deployment": f"{args.cams} cams x 15 fps 640x480 JPEG + {args.robots} robots x (odom, sonar, pose) 10 Hz",
        "deployment_msgs_per_s": round(n / args.seconds, 1),
        "deployment_mb_per_s": round(mb / args.seconds, 2),
        "headroom": round((mb / ours_s) / (mb / args.seconds), 1),
        "file_mb_per_s_of_traffic": round(size_mb / args.seconds, 2),
        "messages": n,
    }
    if args.json:
        print(json.dumps(result))
    else:
        for k, v in result.items():
            print(f"{k:>28}: {v}", file=sys.stdout)
    return 0
