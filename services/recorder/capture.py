"""Feeding a `Recording` from the bus: zenoh callbacks only stamp and enqueue; one writer thread writes.

The queue is bounded in bytes. When it is full (the disk or the encoder cannot keep up) new payloads are
dropped and counted, never silently lost: `dropped` holds every reason, queue overflow included.
"""

from __future__ import annotations

import logging
import threading
import time
from collections import Counter, deque
from collections.abc import Callable
from pathlib import Path

from services.recorder.recording import Recording

log = logging.getLogger("intercept.recorder")

MAX_QUEUED_BYTES = 512 << 20
QUEUE_FULL = "recorder queue full"


class Capture:
    """A bounded queue in front of a `Recording`, drained by a writer thread."""

    def __init__(
        self,
        recording: Recording,
        *,
        max_queued_bytes: int = MAX_QUEUED_BYTES,
        on_drop: Callable[[str, str], None] | None = None,
        clock_ns: Callable[[], int] = time.time_ns,
    ):
        self.recording = recording
        self.max_queued_bytes = max_queued_bytes
        self.received = 0
        self.queue_dropped = 0
        self.peak_queued_bytes = 0
        self.write_errors = 0
        self._on_drop = on_drop
        self._clock_ns = clock_ns
        self._items: deque[tuple[str, bytes, int]] = deque()
        self._queued_bytes = 0
        self._cond = threading.Condition()
        self._closing = False
        self._logged: set[tuple[str, str]] = set()
        self._thread = threading.Thread(target=self._drain, name="recorder-writer", daemon=True)
        self._files: list[Path] = []

    def start(self) -> None:
        """Start the writer thread."""
        self._thread.start()

    def offer(self, key: str, payload: bytes) -> None:
        """Take one sample (called on zenoh's thread: stamp, enqueue, return)."""
        receive_ns = self._clock_ns()
        with self._cond:
            self.received += 1
            if self._closing or self._queued_bytes + len(payload) > self.max_queued_bytes:
                self.queue_dropped += 1
                full = True
            else:
                self._items.append((key, payload, receive_ns))
                self._queued_bytes += len(payload)
                self.peak_queued_bytes = max(self.peak_queued_bytes, self._queued_bytes)
                self._cond.notify()
                full = False
        if full:
            self._dropped(key, QUEUE_FULL)

    def _drain(self) -> None:
        while True:
            with self._cond:
                while not self._items and not self._closing:
                    self._cond.wait(0.5)
                if not self._items and self._closing:
                    return
                key, payload, receive_ns = self._items.popleft()
                self._queued_bytes -= len(payload)
            try:
                reason = self.recording.write(key, payload, receive_ns)
            except Exception as exc:  # noqa: BLE001 - a disk error must not kill the writer silently
                self.write_errors += 1
                reason = f"write error: {exc!r}"
            if reason is not None:
                self._dropped(key, reason)

    def _dropped(self, key: str, reason: str) -> None:
        short = reason.split(":")[0][:80]
        if self._on_drop is not None:
            self._on_drop(key, reason)
        elif (key, short) not in self._logged and len(self._logged) < 1000:
            self._logged.add((key, short))
            log.warning("dropped %s: %s", key, reason)

    def dropped(self) -> dict[str, int]:
        """Every drop so far, by reason (queue overflow, invalid payloads, write errors)."""
        counts = Counter(self.recording.stats.dropped)
        if self.queue_dropped:
            counts[QUEUE_FULL] += self.queue_dropped
        if self.write_errors:
            counts["write error"] += self.write_errors
        return dict(counts)

    def queued_bytes(self) -> int:
        """Bytes waiting for the writer."""
        with self._cond:
            return self._queued_bytes

    def close(self, timeout_s: float = 30.0) -> list[Path]:
        """Stop taking samples, write what is queued (at most `timeout_s`), finish the files."""
        with self._cond:
            self._closing = True
            self._cond.notify_all()
        if self._thread.is_alive():
            self._thread.join(timeout_s)
        if self._thread.is_alive():
            log.error(
                "writer did not drain its queue within %.0f s; %d items lost", timeout_s, len(self._items)
            )
            with self._cond:
                self.queue_dropped += len(self._items)
                self._items.clear()
            self._thread.join(5.0)
        if not self._files:
            self._files = self.recording.close()
        return list(self._files)

    def summary(self) -> dict:
        """Counts for the end-of-recording report (JSON-ready)."""
        stats = self.recording.stats
        return {
            "files": [str(p) for p in (self._files or self.recording.files)],
            "received": self.received,
            "recorded": stats.messages,
            "payload_mb": round(stats.payload_bytes / 1e6, 3),
            "views": stats.views,
            "view_errors": stats.view_errors,
            "dropped": sum(self.dropped().values()),
            "dropped_by_reason": self.dropped(),
            "peak_queued_mb": round(self.peak_queued_bytes / 1e6, 3),
            "per_key": dict(sorted(stats.per_key.items())),
        }
