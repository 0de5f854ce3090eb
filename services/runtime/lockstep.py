"""The lockstep transport: services' own adapters on an in-process bus and a virtual clock.

A `LockstepHub` stands where the zenoh router and the host's clocks stand on a site. Each service instance gets
a `ServiceContext` (`hub.context(...)`) whose bus is a `LockstepBus` and whose clock is the hub's
`VirtualClock`; its adapter's `start(ctx, settings)` runs unchanged. Messages are encoded and validated as on
zenoh. Everything runs on the caller's one thread, in a fixed order, so the same inputs give the same run:

- a put hands the payload to every matching subscription at once, in the order they were declared (the
  receiving context queues it, as zenoh's callback does);
- `hub.advance_to(t_ns)` runs every context's queue until all are empty (contexts in the order they were
  made), then the earliest due timers, queue again, and so on up to `t_ns`;
- a query is answered before `get` returns (the queryable runs at once), and `ctx.request` queues its answer.

Only the transport and the clock differ from a deployment: the adapters, their settings and the message
validation are the same. The simulator (or a test) provides the devices (`services.runtime.devices`).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TypeVar

import zenoh

from schemas.keys import DEFAULT_PREFIX, Keys
from schemas.messages import Message
from services.runtime.bus import Invalid, decode
from services.runtime.clock import VirtualClock
from services.runtime.context import ServiceContext
from services.runtime.devices import Devices

M = TypeVar("M", bound=Message)

#: `advance_to` gives up when the contexts keep each other busy this many rounds without time passing.
MAX_SETTLE_ROUNDS = 10_000


def _ns_at_or_after(t_s: float) -> int:
    """The first whole ns whose time in s (as the clock gives it) is not before `t_s`."""
    t_ns = round(t_s * 1e9)
    return t_ns if t_ns / 1e9 >= t_s else t_ns + 1


class LockstepError(RuntimeError):
    """The lockstep run cannot go on (services that never go idle)."""


class _Payload:
    def __init__(self, data: bytes) -> None:
        self._data = data

    def to_bytes(self) -> bytes:
        return self._data

    def to_string(self) -> str:
        return self._data.decode("utf-8", "replace")


class LockstepQuery:
    """A query as a queryable's callback sees it (the parts of `zenoh.Query` the runtime uses)."""

    def __init__(self, key: str, payload: bytes) -> None:
        self.key_expr = key
        self.payload = _Payload(payload)
        self.replies: list[tuple[str, bytes]] = []
        self.errors: list[bytes] = []

    def __enter__(self) -> LockstepQuery:
        return self

    def __exit__(self, *_exc: object) -> None:
        return None

    def reply(self, key: str, payload: bytes) -> None:
        """Answer with `payload` on `key`."""
        self.replies.append((str(key), bytes(payload)))

    def reply_err(self, payload: bytes) -> None:
        """Answer with an error."""
        self.errors.append(bytes(payload))


@dataclass(eq=False)
class _Entry:
    """A declared subscription, queryable or liveliness token; `undeclare()` removes it."""

    hub: LockstepHub
    kind: str
    key_expr: str
    callback: Callable | None = None
    ke: zenoh.KeyExpr = field(init=False)

    def __post_init__(self) -> None:
        self.ke = zenoh.KeyExpr(self.key_expr)

    def undeclare(self) -> None:
        """Remove it from the hub (idempotent)."""
        self.hub._remove(self)


class LockstepPublisher:
    """Publishes one model on one key of a lockstep bus."""

    def __init__(self, bus: LockstepBus, key: str, model: type[Message]) -> None:
        self._bus, self.key, self._model = bus, key, model

    def put(self, message: Message) -> None:
        """Publish a message (it must be of this publisher's model)."""
        if not isinstance(message, self._model):
            raise TypeError(f"{self.key} publishes {self._model.__name__}, not {type(message).__name__}")
        self._bus._put_bytes(self.key, message.encode())

    def undeclare(self) -> None:
        """Nothing to release in process."""


class LockstepBus:
    """What `Bus` offers, on a hub: the same typed publish, subscribe, query and liveliness."""

    synchronous = True

    def __init__(self, hub: LockstepHub, identity: str) -> None:
        self.hub = hub
        self.identity = identity
        self.keys: Keys = hub.keys
        self.published = 0
        self._entries: list[_Entry] = []
        self._closed = False

    # ------------------------------------------------------------------ publish
    def publisher(self, key: str, model: type[Message], kind: str = "data") -> LockstepPublisher:
        """A publisher of `model` on `key` (QoS kinds do not matter in process: nothing is dropped)."""
        return LockstepPublisher(self, key, model)

    def put(self, key: str, message: Message, kind: str = "data") -> None:
        """Publish one message."""
        self._put_bytes(key, message.encode())

    def _put_bytes(self, key: str, payload: bytes) -> None:
        if self._closed:
            return
        self.published += 1
        self.hub.deliver(key, payload)

    # ------------------------------------------------------------------ subscribe
    def subscribe_raw(self, key_expr: str, callback: Callable[[str, bytes], None]) -> _Entry:
        """Call `callback(key, payload)` for each put on a matching key."""
        return self._declare("sub", key_expr, callback)

    def subscribe(
        self,
        key_expr: str,
        model: type[M],
        handler: Callable[[M, str], None],
        on_invalid: Callable[[Invalid], None] | None = None,
    ) -> _Entry:
        """Decode each sample as `model` and call `handler(message, key)` at once (for harnesses)."""

        def on_raw(key: str, payload: bytes) -> None:
            try:
                message = decode(model, payload)
            except ValueError as exc:
                if on_invalid is not None:
                    on_invalid(Invalid(key, str(exc)))
                return
            handler(message, key)

        return self.subscribe_raw(key_expr, on_raw)

    # ------------------------------------------------------------------ query
    def queryable_raw(self, key_expr: str, callback: Callable[[LockstepQuery], None]) -> _Entry:
        """Call `callback(query)` for each query on a matching key; it answers before `get` returns."""
        return self._declare("queryable", key_expr, callback)

    def get(self, key_expr: str, request: Message, reply_model: type[M], timeout_s: float = 1.0) -> list[M]:
        """Ask the matching queryables; their valid replies (error replies and invalid ones are dropped)."""
        out: list[M] = []
        for query in self.hub.query(key_expr, request.encode()):
            for _key, payload in query.replies:
                try:
                    out.append(decode(reply_model, payload))
                except ValueError:
                    continue
        return out

    # ------------------------------------------------------------------ liveliness
    def declare_alive(self, key: str) -> _Entry:
        """A liveliness token: listed by `alive()` until undeclared or the bus closes."""
        return self._declare("token", key, None)

    def alive(self, key_expr: str, timeout_s: float = 1.0) -> list[str]:
        """Keys of the live tokens matching `key_expr`."""
        return self.hub.alive(key_expr)

    # ------------------------------------------------------------------ lifecycle
    def _declare(self, kind: str, key_expr: str, callback: Callable | None) -> _Entry:
        entry = _Entry(self.hub, kind, key_expr, callback)
        self.hub._add(entry)
        self._entries.append(entry)
        return entry

    def close(self) -> None:
        """Undeclare everything (idempotent)."""
        self._closed = True
        for entry in reversed(self._entries):
            entry.undeclare()
        self._entries.clear()

    def __enter__(self) -> LockstepBus:
        return self

    def __exit__(self, *_exc: object) -> None:
        self.close()


class LockstepHub:
    """The in-process bus, the virtual clock and the order services run in."""

    def __init__(self, prefix: str = DEFAULT_PREFIX, start_ns: int = 0) -> None:
        self.keys = Keys(prefix)
        self.clock = VirtualClock(start_ns)
        self.contexts: list[ServiceContext] = []
        self._entries: list[_Entry] = []
        self._match: dict[tuple[str, str], bool] = {}
        self._subscribers: dict[str, list[_Entry]] = {}  # key -> matching subscriptions (cleared on change)

    # ------------------------------------------------------------------ parts
    def bus(self, identity: str) -> LockstepBus:
        """A bus for a harness or a client (not a service: it has no queue; its handlers run at once)."""
        return LockstepBus(self, identity)

    def context(self, service: str, instance_id: str, devices: Devices | None = None) -> ServiceContext:
        """A service instance's context on this hub; hand it to the adapter's `start(ctx, settings)`."""
        bus = LockstepBus(self, f"{service}-{instance_id}")
        ctx = ServiceContext(service, instance_id, bus, clock=self.clock, devices=devices)  # type: ignore[arg-type]
        self.contexts.append(ctx)
        return ctx

    def close(self) -> None:
        """Stop every service (newest first), running its stop callbacks."""
        for ctx in reversed(self.contexts):
            ctx.shutdown()
        self.contexts.clear()

    # ------------------------------------------------------------------ delivery
    def _add(self, entry: _Entry) -> None:
        self._entries.append(entry)
        self._subscribers.clear()

    def _remove(self, entry: _Entry) -> None:
        if entry in self._entries:
            self._entries.remove(entry)
            self._subscribers.clear()

    def _matches(self, entry: _Entry, key: str) -> bool:
        pair = (entry.key_expr, key)
        hit = self._match.get(pair)
        if hit is None:
            hit = self._match[pair] = entry.ke.intersects(zenoh.KeyExpr(key))
        return hit

    def deliver(self, key: str, payload: bytes) -> None:
        """Hand a put to every matching subscription, in declaration order."""
        subscribers = self._subscribers.get(key)
        if subscribers is None:
            subscribers = [e for e in self._entries if e.kind == "sub" and self._matches(e, key)]
            self._subscribers[key] = subscribers
        for entry in subscribers:
            entry.callback(key, payload)  # type: ignore[misc]

    def query(self, key_expr: str, payload: bytes) -> list[LockstepQuery]:
        """Run every matching queryable on a query; the answered queries."""
        out = []
        for entry in list(self._entries):
            if entry.kind == "queryable" and self._matches(entry, key_expr):
                query = LockstepQuery(key_expr, payload)
                entry.callback(query)  # type: ignore[misc]
                out.append(query)
        return out

    def alive(self, key_expr: str) -> list[str]:
        """Keys of the live tokens matching `key_expr`."""
        ke = zenoh.KeyExpr(key_expr)
        return sorted(e.key_expr for e in self._entries if e.kind == "token" and ke.intersects(e.ke))

    # ------------------------------------------------------------------ time
    def settle(self) -> None:
        """Run every context's queue until all are empty (no time passes)."""
        for _ in range(MAX_SETTLE_ROUNDS):
            if sum(ctx.run_pending() for ctx in self.contexts) == 0:
                return
        raise LockstepError(
            f"services still busy after {MAX_SETTLE_ROUNDS} rounds at {self.clock.now_ns()} ns"
        )

    def advance_to(self, t_ns: int) -> None:
        """Run queues and timers in time order up to `t_ns`; the clock ends at `t_ns`."""
        self.settle()
        while True:
            due = [d for d in (ctx.next_timer_s() for ctx in self.contexts) if d is not None]
            if not due:
                break
            due_ns = max(self.clock.now_ns(), _ns_at_or_after(min(due)))
            if due_ns > t_ns:
                break
            self.clock.advance_to(due_ns)
            for ctx in self.contexts:
                ctx.run_due_timers()
            self.settle()
        self.clock.advance_to(max(t_ns, self.clock.now_ns()))
        self.settle()
