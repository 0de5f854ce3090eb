"""What a service adapter is handed: typed bus access whose handlers all run on one worker thread, timers,
queries answered later, work off the worker thread, devices, events, health and a clean stop.

zenoh delivers samples on its own threads; a long callback there drops messages. So callbacks only enqueue
the raw payload; validation and the handler run on the service's worker thread, in arrival order. A
`latest_only` subscription keeps just the newest payload (frames: a late frame is worthless).

The context does not know its transport. Live it holds a zenoh `Bus`, the host's clocks and devices, and
`spin()` runs the worker loop. In lockstep evaluation (`services.runtime.lockstep`) it holds an in-process
bus, a virtual clock and the simulator's devices, and the lockstep hub runs its queue and timers
(`run_pending`, `run_due_timers`) in a fixed order, so the same seed gives the same run.
"""

from __future__ import annotations

import heapq
import itertools
import logging
import os
import queue
import threading
import traceback
from collections import defaultdict
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from typing import Any, TypeVar

import zenoh

from schemas.keys import Keys
from schemas.messages import Event, EventKind, Health, Message
from services.runtime.bus import Bus, TypedPublisher, decode, default_max_bytes, reply
from services.runtime.clock import Clock, WallClock
from services.runtime.devices import Devices, LiveDevices

M = TypeVar("M", bound=Message)
T = TypeVar("T")

#: Bound of the worker queue; beyond it new inputs are dropped (and counted) rather than piling up.
MAX_QUEUED = 10_000
#: At most this many log lines per (source, reason) every LOG_WINDOW_S; the rest are counted.
LOG_BURST = 5
LOG_WINDOW_S = 10.0
#: At most this many queries wait for `request` to send them; beyond it a request fails at once.
MAX_PENDING_REQUESTS = 256
#: The drop reason of samples replaced by a newer one before the worker reached them (`latest_only`).
SUPERSEDED = "superseded by a newer sample"


class ServiceContext:
    """One running service instance."""

    def __init__(
        self,
        service: str,
        instance_id: str,
        bus: Bus,
        *,
        clock: Clock | None = None,
        devices: Devices | None = None,
        health_period_s: float = 2.0,
    ):
        self.service = service
        self.instance_id = instance_id
        self.bus = bus
        self.clock: Clock = clock or WallClock()
        self.devices: Devices = devices or LiveDevices(self)
        self.keys: Keys = bus.keys
        self.log = logging.getLogger(f"intercept.{service}.{instance_id}")
        self.stopping = threading.Event()
        self.received = 0
        self.dropped = 0
        self.errors = 0
        self.drop_reasons: dict[str, int] = defaultdict(int)
        self.status = "ok"
        self.status_detail = ""
        self._started = self.clock.monotonic_s()
        self._last_input: float | None = None
        self._queue: queue.Queue[Callable[[], None]] = queue.Queue(MAX_QUEUED)
        self._timers: list[tuple[float, int, float, Callable[[], None]]] = []
        self._timer_ids = itertools.count()
        self._stop_callbacks: list[Callable[[], None]] = []
        self._stop_work: list[tuple[Callable[[], None], Callable[[], bool], float]] = []
        self._stop_work_since: float | None = None
        self._requests: ThreadPoolExecutor | None = None
        self._pending_requests = 0
        self._log_windows: dict[tuple[str, str], list[float]] = {}
        self._counter_lock = threading.Lock()
        self._health_pub = bus.publisher(self.keys.health(service, instance_id), Health)
        self._alive = bus.declare_alive(self.keys.alive(service, instance_id))
        self._event_pubs: dict[EventKind, TypedPublisher] = {}
        self.inputs: list[str] = []
        self.every(health_period_s, self.publish_health)

    # ------------------------------------------------------------------ publishing
    def publisher(self, key: str, model: type[Message], kind: str = "data") -> TypedPublisher:
        """A typed publisher; counted in health."""
        return self.bus.publisher(key, model, kind)  # type: ignore[arg-type]

    def event(self, kind: EventKind, text: str, severity: str = "info", **fields: Any) -> Event:
        """Publish an event on `event/<kind>` and log it."""
        pub = self._event_pubs.get(kind)
        if pub is None:
            pub = self._event_pubs[kind] = self.bus.publisher(self.keys.event(kind.value), Event)
        event = Event(
            stamp_ns=self.now_ns(),
            kind=kind,
            severity=severity,  # type: ignore[arg-type]
            service=self.service,
            instance_id=self.instance_id,
            text=text,
            **fields,
        )
        pub.put(event)
        (self.log.warning if severity != "info" else self.log.info)("event %s: %s", kind.value, text)
        return event

    # ------------------------------------------------------------------ subscribing
    def subscribe(
        self,
        key_expr: str,
        model: type[M],
        handler: Callable[[M, str], None],
        *,
        latest_only: bool = False,
        max_payload_bytes: int | None = None,
    ) -> zenoh.Subscriber:
        """Run `handler(message, key)` on the worker thread for each valid sample on `key_expr`.

        `latest_only`: while the worker is busy, keep only the newest sample of each key."""
        limit = max_payload_bytes if max_payload_bytes is not None else default_max_bytes(model)
        self.inputs.append(key_expr)

        def work(key: str, payload: bytes) -> None:
            try:
                message = decode(model, payload, limit)
            except ValueError as exc:
                self.count_drop(key, str(exc))
                return
            self._note_input()
            self._run(handler, message, key)

        if latest_only:
            # The newest payload per key (a wildcard subscription covers many cameras: one slot each).
            slots: dict[str, bytes] = {}
            slot_lock = threading.Lock()

            def take_latest(key: str) -> None:
                with slot_lock:
                    payload = slots.pop(key, None)
                if payload is not None:
                    work(key, payload)

            def on_raw(key: str, payload: bytes) -> None:
                with slot_lock:
                    pending = key in slots
                    slots[key] = payload
                if pending:
                    self._count_superseded()
                else:
                    self._enqueue(lambda: take_latest(key), key)
        else:

            def on_raw(key: str, payload: bytes) -> None:
                self._enqueue(lambda: work(key, payload), key)

        return self.bus.subscribe_raw(key_expr, on_raw)

    def queryable(
        self, key_expr: str, model: type[M], handler: Callable[[M, str], Message | None]
    ) -> zenoh.Queryable:
        """Answer queries on `key_expr`: `handler(request, key)` runs on the worker thread."""
        self.inputs.append(key_expr)

        def work(query: zenoh.Query) -> None:
            with query:
                key = str(query.key_expr)
                payload = query.payload.to_bytes() if query.payload is not None else b""
                try:
                    request = decode(model, payload)
                except ValueError as exc:
                    self.count_drop(key, str(exc))
                    query.reply_err(str(exc).encode())
                    return
                self._note_input()
                answer = self._run(handler, request, key)
                if answer is not None:
                    reply(query, answer)

        if self.synchronous:  # lockstep: one thread, and the asker waits for the answer
            return self.bus.queryable_raw(key_expr, work)
        return self.bus.queryable_raw(key_expr, lambda q: self._enqueue(lambda: work(q), str(q.key_expr)))

    def get(self, key_expr: str, request: Message, reply_model: type[M], timeout_s: float = 1.0) -> list[M]:
        """Query the bus and wait (at most `timeout_s`) for the valid replies (blocks the caller)."""
        return self.bus.get(key_expr, request, reply_model, timeout_s)

    def request(
        self,
        key_expr: str,
        request: Message,
        reply_model: type[M],
        on_replies: Callable[[list[M], str], None],
        timeout_s: float = 1.0,
    ) -> None:
        """Query the bus without waiting: `on_replies(replies, failure)` runs on the worker thread when the
        answers are in (`failure` is "" unless the query itself failed). Queries go out one at a time, in
        the order asked; with MAX_PENDING_REQUESTS waiting, a new one fails at once (counted as a drop)."""

        def ask() -> None:
            try:
                replies, failure = self.bus.get(key_expr, request, reply_model, timeout_s), ""
            except Exception as exc:  # noqa: BLE001 - the bus refused the query: the caller hears why
                replies, failure = [], f"query on {key_expr} failed: {exc}"
            with self._counter_lock:
                self._pending_requests -= 1
            self._enqueue(lambda: on_replies(replies, failure), key_expr)

        with self._counter_lock:
            full = self._pending_requests >= MAX_PENDING_REQUESTS
            if not full:
                self._pending_requests += 1
        if full:
            self.count_drop(key_expr, "too many queries waiting")
            self._enqueue(lambda: on_replies([], f"query on {key_expr} not sent: too many waiting"), key_expr)
            return
        if self.synchronous:
            ask()
            return
        if self._requests is None:
            self._requests = ThreadPoolExecutor(1, thread_name_prefix=f"{self.service}-requests")
        self._requests.submit(ask)

    def background(
        self, fn: Callable[[], T], on_done: Callable[[T], None], on_error: Callable[[Exception], None]
    ) -> None:
        """Run `fn()` off the worker thread (seconds of work, e.g. building a table); then `on_done(result)`
        or `on_error(exception)` on the worker thread."""

        def work() -> None:
            try:
                result = fn()
            except Exception as exc:  # noqa: BLE001 - reported to the caller, not a crash
                self._enqueue(lambda error=exc: on_error(error), "background")
                return
            self._enqueue(lambda: on_done(result), "background")

        if self.synchronous:
            work()
        else:
            threading.Thread(target=work, name=f"{self.service}-background", daemon=True).start()

    @property
    def synchronous(self) -> bool:
        """True on a lockstep bus: one thread runs everything, queries are answered before `get` returns."""
        return bool(getattr(self.bus, "synchronous", False))

    # ------------------------------------------------------------------ scheduling
    def every(self, period_s: float, fn: Callable[[], None]) -> None:
        """Run `fn()` on the worker thread every `period_s` seconds."""
        if period_s <= 0:
            raise ValueError("period_s must be positive")
        heapq.heappush(
            self._timers, (self.clock.monotonic_s() + period_s, next(self._timer_ids), period_s, fn)
        )

    def call_soon(self, fn: Callable[[], None]) -> None:
        """Hand `fn` to the worker thread (safe from any thread)."""
        self._enqueue(fn, "call_soon")

    def on_stop(self, fn: Callable[[], None]) -> None:
        """Run `fn()` when the service stops (in reverse order of registration)."""
        self._stop_callbacks.append(fn)

    def before_stop(self, begin: Callable[[], None], done: Callable[[], bool], max_s: float = 1.0) -> None:
        """Work that takes time when the service is asked to stop (a robot's clean disconnect): `begin()` runs
        on the worker thread, which goes on running handlers and timers until `done()` is true or `max_s`
        have passed on this context's clock; then the stop callbacks run. `shutdown()` without the worker
        loop (lockstep) runs `begin()` and goes straight on."""
        self._stop_work.append((begin, done, max_s))

    def now_ns(self) -> int:
        """Time of day in ns from this context's clock, for stamping at receipt (adapters only; cores use
        message stamps)."""
        return self.clock.now_ns()

    # ------------------------------------------------------------------ health and drops
    def count_drop(self, source: str, reason: str) -> None:
        """Count a dropped input and log one line for it (rate-limited per source and reason)."""
        short = reason.split(":")[0][:80]
        with self._counter_lock:
            self.dropped += 1
            self.drop_reasons[short] += 1
        self._log_limited(source, short, f"dropped {source}: {reason}")

    def _count_superseded(self) -> None:
        # A newer sample replaced one the worker had not reached (latest_only): dropped by design, so counted
        # but not logged.
        with self._counter_lock:
            self.dropped += 1
            self.drop_reasons[SUPERSEDED] += 1

    def set_status(self, status: str, detail: str = "") -> None:
        """Set the status reported in health ("ok", "degraded" or "fault")."""
        self.status, self.status_detail = status, detail[:1024]

    def health(self) -> Health:
        """This instance's health now."""
        now = self.clock.monotonic_s()
        with self._counter_lock:
            return Health(
                stamp_ns=self.now_ns(),
                service=self.service,
                instance_id=self.instance_id,
                pid=os.getpid(),
                uptime_s=now - self._started,
                received=self.received,
                published=self.bus.published,
                dropped=self.dropped,
                errors=self.errors,
                last_input_age_s=None if self._last_input is None else now - self._last_input,
                drop_reasons=dict(self.drop_reasons),
                status=self.status,  # type: ignore[arg-type]
                detail=self.status_detail,
                inputs=tuple(self.inputs),
            )

    def publish_health(self) -> None:
        """Publish a health message now."""
        self._health_pub.put(self.health())

    # ------------------------------------------------------------------ the worker loop
    def spin(self) -> None:
        """Run handlers and timers on this thread until `stop()` (or SIGINT/SIGTERM via `run_service`)."""
        try:
            while not self._stopped():
                timeout = 0.2
                if self._timers:
                    timeout = min(timeout, max(0.0, self._timers[0][0] - self.clock.monotonic_s()))
                try:
                    item = self._queue.get(timeout=timeout)
                except queue.Empty:
                    item = None
                if item is not None:
                    self._run(item)
                self.run_due_timers()
        finally:
            self.shutdown()

    def stop(self) -> None:
        """Ask the worker loop to finish (safe from any thread or signal handler)."""
        self.stopping.set()

    def _stopped(self) -> bool:
        """Whether the worker loop is done: a stop was asked and the `before_stop` work is over."""
        if not self.stopping.is_set():
            return False
        if not self._stop_work:
            return True
        now = self.clock.monotonic_s()
        if self._stop_work_since is None:
            self._begin_stop_work(now)
        assert self._stop_work_since is not None
        if now - self._stop_work_since >= max(max_s for _, _, max_s in self._stop_work):
            return True
        return all(self._run(done) for _, done, _ in self._stop_work)

    def _begin_stop_work(self, now: float) -> None:
        if self._stop_work_since is None:
            self._stop_work_since = now
            for begin, _, _ in self._stop_work:
                self._run(begin)

    def run_pending(self) -> int:
        """Run every queued item now, including those queued meanwhile; how many ran (lockstep driving)."""
        ran = 0
        while not self._queue.empty():
            try:
                item = self._queue.get_nowait()
            except queue.Empty:
                break
            self._run(item)
            ran += 1
        return ran

    def next_timer_s(self) -> float | None:
        """When the next timer is due on this context's clock (None without timers)."""
        return self._timers[0][0] if self._timers else None

    def run_due_timers(self) -> None:
        """Run the timers due by now; a timer that fell behind skips its missed ticks."""
        now = self.clock.monotonic_s()
        while self._timers and self._timers[0][0] <= now:
            due, tid, period, fn = heapq.heappop(self._timers)
            self._run(fn)
            next_due = due + period
            if next_due < now:  # fell behind: skip missed ticks rather than bursting
                next_due = now + period
            heapq.heappush(self._timers, (next_due, tid, period, fn))

    def _run(self, fn: Callable[..., Any], *args: Any) -> Any:
        try:
            return fn(*args)
        except Exception as exc:  # noqa: BLE001 - a bad input or bug must not kill the service
            with self._counter_lock:
                self.errors += 1
            self._log_limited(
                "handler",
                type(exc).__name__,
                f"error in handler: {exc!r}\n{traceback.format_exc(limit=4)}",
                logging.ERROR,
            )
            return None

    def _enqueue(self, fn: Callable[[], None], source: str) -> None:
        try:
            self._queue.put_nowait(fn)
        except queue.Full:
            self.count_drop(source, "worker queue full")

    def _note_input(self) -> None:
        with self._counter_lock:
            self.received += 1
            self._last_input = self.clock.monotonic_s()

    def _log_limited(self, source: str, reason: str, line: str, level: int = logging.WARNING) -> None:
        now = self.clock.monotonic_s()
        window = self._log_windows.setdefault((source, reason), [])
        window[:] = [t for t in window if now - t < LOG_WINDOW_S]
        if len(window) < LOG_BURST:
            window.append(now)
            self.log.log(level, line)

    def shutdown(self) -> None:
        """Run the stop callbacks (newest first), end pending queries and close the bus."""
        self.stopping.set()
        self._begin_stop_work(self.clock.monotonic_s())
        for fn in reversed(self._stop_callbacks):
            self._run(fn)
        self._stop_callbacks.clear()
        if self._requests is not None:
            self._requests.shutdown(wait=False, cancel_futures=True)
        self.bus.close()
