"""`intercept replay`: put recorded messages back on the bus with their original timing.

    intercept replay FILE... [--rate R] [--loop] [--start S] [--end S] [--keys EXPR ...] [--remap cam0=cam9 ...]

Messages go out exactly as recorded (byte for byte) unless a remap renames an id they carry. Services take
time from message stamps, so a replayed session can be run through a changed detector or localizer offline.
With `--loop` the same stamps repeat each time round.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import queue
import signal
import sys
import threading
import time
from collections import Counter, deque
from pathlib import Path

import zenoh

from schemas.keys import Keys
from services.recorder.playback import (
    KeyFilter,
    Remap,
    TapeMessage,
    due_offset_ns,
    parse_remap,
    read_tape,
    recorded_keys,
    recording_span_ns,
)
from services.runtime import Bus, BusConfig
from services.runtime.errors import CommandParser, UserError, non_negative_float, positive_float, zenoh_reason

PROGRESS_PERIOD_S = 0.2
LINGER_S = 0.3
#: Lateness figures in the summary cover at most this many (the latest) messages.
LATE_SAMPLES = 100_000
PREFILL_TIMEOUT_S = 10.0
#: The first message goes out this long after the read-ahead is full, with nothing else running.
LEAD_NS = 50_000_000
WARM_UP_BYTES = 32_000
WARM_UP_PERIOD_NS = 5_000_000
#: The sending thread waits at most this long for the GIL while the reader parses (Python's default: 5 ms).
SWITCH_INTERVAL_S = 0.0005


def _publish_options(keys: Keys, key: str) -> dict:
    """QoS of a replayed key: commands ahead of data, as live; nothing dropped (a tape should arrive whole)."""
    try:
        parts = keys.parse(key)
    except ValueError:
        parts = []
    if len(parts) == 3 and parts[0] == "robot" and parts[2] in ("cmd_vel", "estop"):
        return {
            "congestion_control": zenoh.CongestionControl.BLOCK,
            "priority": zenoh.Priority.REAL_TIME,
            "express": True,
        }
    return {"congestion_control": zenoh.CongestionControl.BLOCK, "priority": zenoh.Priority.DATA}


class _Publishers:
    """One raw zenoh publisher per replayed key, declared on first use."""

    def __init__(self, bus: Bus):
        self.bus = bus
        self._pubs: dict[str, zenoh.Publisher] = {}

    def declare(self, key: str) -> zenoh.Publisher:
        """The publisher of a key, declared now if it is new."""
        pub = self._pubs.get(key)
        if pub is None:
            options = _publish_options(self.bus.keys, key)
            pub = self._pubs[key] = self.bus.session.declare_publisher(key, **options)
        return pub

    def warm_up(self, until_ns: int) -> None:
        """Keep the link to the router busy until `until_ns` (perf counter) on a key outside the bus prefix,
        so the first real message does not pay for waking an idle link (measured: ~10 ms at start)."""
        warm = self.bus.session.declare_publisher(Keys(f"{self.bus.keys.prefix}-replay").bench("warmup"))
        filler = bytes(WARM_UP_BYTES)
        while time.perf_counter_ns() < until_ns - WARM_UP_PERIOD_NS:
            warm.put(filler)
            time.sleep(WARM_UP_PERIOD_NS / 1e9)
        warm.undeclare()

    def put(self, key: str, payload: bytes) -> None:
        """Send a payload as it is."""
        self.declare(key).put(payload)

    def close(self) -> None:
        for pub in self._pubs.values():
            with contextlib.suppress(Exception):
                pub.undeclare()
        self._pubs.clear()


class _Prefetch:
    """Reads the tape on its own thread, a bounded distance ahead, so decompressing a chunk never delays a send."""

    _END = object()

    def __init__(self, tape, depth: int = 4096):  # noqa: ANN001 - iterator of TapeMessage
        self._queue: queue.Queue = queue.Queue(depth)
        self._tape = tape
        self._stop = threading.Event()
        self.error: BaseException | None = None
        self._filled = threading.Event()
        threading.Thread(target=self._fill, name="replay-reader", daemon=True).start()

    def wait_filled(self, timeout_s: float) -> None:
        """Wait until the read-ahead is full (or the tape is read): reading then competes less with sending."""
        self._filled.wait(timeout_s)

    def _fill(self) -> None:
        try:
            for message in self._tape:
                while not self._stop.is_set():
                    try:
                        self._queue.put(message, timeout=0.1)
                        break
                    except queue.Full:
                        self._filled.set()
                if self._stop.is_set():
                    return
        except BaseException as exc:  # noqa: BLE001 - reported by the consumer
            self.error = exc
        self._filled.set()
        self._queue.put(self._END)

    def __iter__(self):  # noqa: ANN204
        while (item := self._queue.get()) is not self._END:
            yield item
        if self.error is not None:
            raise self.error

    def close(self) -> None:
        self._stop.set()


class _Progress:
    """A one-line progress bar on stderr."""

    def __init__(self, total_s: float, enabled: bool, width: int = 30):
        self.total_s = max(total_s, 1e-9)
        self.enabled = enabled
        self.width = width
        self._next = 0.0

    def show(self, done_s: float, sent: int, loop: int, force: bool = False) -> None:
        now = time.monotonic()
        if not self.enabled or (now < self._next and not force):
            return
        self._next = now + PROGRESS_PERIOD_S
        frac = min(1.0, max(0.0, done_s / self.total_s))
        bar = "#" * int(frac * self.width)
        loop_txt = f"  loop {loop}" if loop > 1 else ""
        sys.stderr.write(
            f"\rreplay [{bar:<{self.width}}] {frac * 100:5.1f}%  {done_s:6.1f}/{self.total_s:.1f} s  "
            f"{sent} msgs{loop_txt}"
        )
        sys.stderr.flush()

    def end(self) -> None:
        if self.enabled:
            sys.stderr.write("\n")
            sys.stderr.flush()


def _parser() -> argparse.ArgumentParser:
    p = CommandParser(prog="intercept replay", description="Replay MCAP recordings onto the bus.")
    p.add_argument("files", nargs="+", type=Path, help="MCAP files (the parts of a recording, or several)")
    p.add_argument("--rate", type=positive_float, default=1.0, help="speed factor (1 = original timing)")
    p.add_argument("--loop", action="store_true", help="start again at the end, until Ctrl-C")
    p.add_argument(
        "--start", type=non_negative_float, default=None, help="skip the first S seconds of the recording"
    )
    p.add_argument(
        "--end", type=non_negative_float, default=None, help="stop at S seconds into the recording"
    )
    p.add_argument(
        "--keys", nargs="+", default=None, metavar="EXPR", help="replay only these key expressions"
    )
    p.add_argument("--remap", nargs="+", default=[], metavar="OLD=NEW", help="rename camera/robot ids")
    p.add_argument("--remap-keys-only", action="store_true", help="rename ids in keys, not in payloads")
    p.add_argument(
        "--settle-s", type=non_negative_float, default=0.5, help="wait after joining the bus before sending"
    )
    p.add_argument("--no-progress", action="store_true", help="no progress bar on stderr")
    p.add_argument("--json", action="store_true", help="print a summary as one JSON object on stdout")
    return p


def main(argv: list[str]) -> int:
    """Run `intercept replay`; raises UserError for a bad option or file, or no router."""
    args = _parser().parse_args(argv)
    missing = [str(f) for f in args.files if not f.is_file()]
    if missing:
        raise UserError(f"no such file: {', '.join(missing)}: give MCAP files from `intercept record`")
    try:
        first_ns, last_ns = recording_span_ns(args.files)
        keys_filter = KeyFilter(args.keys)
        remap_ids = parse_remap(args.remap)
    except ValueError as exc:
        raise UserError(str(exc)) from None
    except zenoh.ZError as exc:
        raise UserError(f"--keys: {zenoh_reason(exc)}") from None
    start_ns = first_ns + int(args.start * 1e9) if args.start is not None else None
    end_ns = first_ns + int(args.end * 1e9) if args.end is not None else None
    window_first = start_ns if start_ns is not None else first_ns
    window_last = min(end_ns, last_ns) if end_ns is not None else last_ns
    bus = Bus(BusConfig.from_env())  # BusError: no router
    try:
        remap = Remap(bus.keys, remap_ids, keys_only=args.remap_keys_only)
    except ValueError as exc:
        bus.close()
        raise UserError(str(exc)) from None
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    publishers = _Publishers(bus)
    sys.setswitchinterval(SWITCH_INTERVAL_S)
    progress = _Progress((window_last - window_first) / 1e9 / args.rate, enabled=not args.no_progress)
    sent: Counter = Counter()
    dropped: Counter = Counter()
    late_ns: deque[int] = deque(maxlen=LATE_SAMPLES)
    loops = 0
    started = time.monotonic()
    try:
        for key in recorded_keys(args.files):
            if keys_filter(key):
                publishers.declare(remap.key(key))  # before the clock starts: a first put must not be late
        stop.wait(max(0.0, args.settle_s))
        while not stop.is_set():
            loops += 1
            tape = _Prefetch(_selected(read_tape(args.files, start_ns, end_ns), keys_filter))
            tape.wait_filled(PREFILL_TIMEOUT_S)
            t0 = time.perf_counter_ns() + LEAD_NS
            publishers.warm_up(t0)
            for message in tape:
                due = t0 + due_offset_ns(message.log_ns, window_first, args.rate)
                while (wait_ns := due - time.perf_counter_ns()) > 0 and not stop.is_set():
                    time.sleep(min(wait_ns / 1e9, 0.1))
                    progress.show((time.perf_counter_ns() - t0) / 1e9, sum(sent.values()), loops)
                if stop.is_set():
                    break
                late_ns.append(time.perf_counter_ns() - due)
                if _send(publishers, remap, message, dropped):
                    sent[message.key] += 1
                progress.show((time.perf_counter_ns() - t0) / 1e9, sum(sent.values()), loops)
            tape.close()
            if not args.loop:
                break
        progress.show(progress.total_s, sum(sent.values()), loops, force=True)
        progress.end()
        stop.wait(LINGER_S)
    finally:
        publishers.close()
        bus.close()
    summary = {
        "published": sum(sent.values()),
        "dropped": sum(dropped.values()),
        "dropped_by_reason": dict(dropped),
        "loops": loops,
        "wall_s": round(time.monotonic() - started, 3),
        "late_ms_p95": round(_percentile(late_ns, 95) / 1e6, 3),
        "late_ms_max": round(max(late_ns, default=0) / 1e6, 3),
        "per_key": dict(sorted(sent.items())),
    }
    print(f"replayed {summary['published']} messages; dropped {summary['dropped']}", file=sys.stderr)
    if args.json:
        print(json.dumps(summary))
    return 0


def _selected(tape, keys_filter: KeyFilter):  # noqa: ANN001, ANN202 - generator of TapeMessage
    for message in tape:
        if keys_filter(message.key):
            yield message


def _send(publishers: _Publishers, remap: Remap, message: TapeMessage, dropped: Counter) -> bool:
    try:
        out = remap.apply(message)
    except ValueError as exc:
        reason = str(exc).split(":")[0][:80]
        if not dropped[reason]:
            print(f"\nreplay: dropped {message.key}: {exc}", file=sys.stderr)
        dropped[reason] += 1
        return False
    publishers.put(out.key, out.payload)
    return True


def _percentile(values: deque[int], q: float) -> float:
    if not values:
        return 0.0
    ordered = sorted(values)
    return float(ordered[min(len(ordered) - 1, int(round(q / 100 * (len(ordered) - 1))))])
