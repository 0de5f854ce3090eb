"""A typed zenoh session: publish, subscribe, query and liveliness with pydantic messages.

`Bus` is the one place that touches zenoh. Services use it through `ServiceContext` (which moves work out of
zenoh's callback threads); tests and small clients (CLI, alarm subscribers) use it directly.
"""

from __future__ import annotations

import contextlib
import logging
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal, TypeVar

import zenoh
from pydantic import ValidationError

from schemas.keys import Keys
from schemas.messages import Message
from services.runtime.config import BusConfig
from services.runtime.errors import zenoh_reason

log = logging.getLogger("intercept.bus")

M = TypeVar("M", bound=Message)
PublishKind = Literal["data", "frame", "command"]

#: Payloads larger than this are dropped before parsing (frames have their own, larger limit).
MAX_JSON_PAYLOAD_BYTES = 1 << 20
MAX_FRAME_PAYLOAD_BYTES = 32 << 20


class BusError(RuntimeError):
    """The bus could not be reached or used; the message says what to check."""


@dataclass(frozen=True)
class Invalid:
    """A payload that failed validation: where it came from and why."""

    key: str
    reason: str


def decode(model: type[M], payload: bytes, max_bytes: int | None = None) -> M:
    """Validate payload bytes as `model`; raises ValueError with a one-line reason."""
    limit = max_bytes if max_bytes is not None else default_max_bytes(model)
    if len(payload) > limit:
        raise ValueError(f"payload of {len(payload)} bytes exceeds limit {limit}")
    try:
        return model.decode(payload)
    except ValidationError as exc:
        first = exc.errors()[0]
        where = ".".join(str(p) for p in first.get("loc", ())) or "payload"
        raise ValueError(f"invalid {model.schema_name()}: {where}: {first.get('msg', 'invalid')}") from None
    except (ValueError, UnicodeDecodeError) as exc:
        raise ValueError(f"invalid {model.schema_name()}: {str(exc)[:200]}") from None


def default_max_bytes(model: type[Message]) -> int:
    """The payload size limit for a model: frames are large, everything else is small JSON."""
    from schemas.messages import CameraFrame

    return MAX_FRAME_PAYLOAD_BYTES if issubclass(model, CameraFrame) else MAX_JSON_PAYLOAD_BYTES


class TypedPublisher:
    """Publishes one model on one key."""

    def __init__(
        self, publisher: zenoh.Publisher, model: type[Message], key: str, on_put: Callable[[], None]
    ):
        self._publisher = publisher
        self._model = model
        self.key = key
        self._on_put = on_put

    def put(self, message: Message) -> None:
        """Publish a message (it must be of this publisher's model)."""
        if not isinstance(message, self._model):
            raise TypeError(f"{self.key} publishes {self._model.__name__}, not {type(message).__name__}")
        self._publisher.put(message.encode())
        self._on_put()

    def undeclare(self) -> None:
        """Stop publishing on this key."""
        self._publisher.undeclare()


_PUBLISH_QOS: dict[str, dict] = {
    # A late frame is worthless: drop under congestion.
    "frame": {"congestion_control": zenoh.CongestionControl.DROP, "priority": zenoh.Priority.DATA},
    # Commands and e-stop: never dropped, ahead of data, sent at once.
    "command": {
        "congestion_control": zenoh.CongestionControl.BLOCK,
        "priority": zenoh.Priority.REAL_TIME,
        "express": True,
    },
    "data": {"congestion_control": zenoh.CongestionControl.DROP, "priority": zenoh.Priority.DATA},
}


class Bus:
    """A zenoh session with typed helpers, under one key prefix."""

    def __init__(self, config: BusConfig | None = None, *, open_timeout_s: float | None = None):
        """Open a session (retrying for `open_timeout_s`, default the config's `zenoh_open_timeout_s`);
        raises BusError when the router cannot be reached or the TLS files cannot be used."""
        self.config = config or BusConfig.from_env()
        if open_timeout_s is None:
            open_timeout_s = self.config.zenoh_open_timeout_s
        self.keys = Keys(self.config.prefix)
        self.published = 0
        self._lock = threading.Lock()
        self._entities: list = []
        try:
            level, mode = self.config.security_mode("bus")
        except (ValueError, RuntimeError) as exc:  # InsecureError, unusable TLS files
            raise BusError(str(exc)) from None
        self.session = _open_with_retry(self.config, open_timeout_s)
        logging.getLogger("intercept.security").log(level, mode)  # once connected: a failure says only why

    # ------------------------------------------------------------------ publish
    def publisher(self, key: str, model: type[Message], kind: PublishKind = "data") -> TypedPublisher:
        """A publisher of `model` on `key`; `kind` picks the QoS (frames drop, commands block and jump)."""
        pub = self.session.declare_publisher(key, **_PUBLISH_QOS[kind])
        self._entities.append(pub)
        return TypedPublisher(pub, model, key, self._count_put)

    def put(self, key: str, message: Message, kind: PublishKind = "data") -> None:
        """Publish one message without declaring a publisher."""
        self.session.put(key, message.encode(), **_PUBLISH_QOS[kind])
        self._count_put()

    def _count_put(self) -> None:
        with self._lock:
            self.published += 1

    # ------------------------------------------------------------------ subscribe
    def subscribe_raw(self, key_expr: str, callback: Callable[[str, bytes], None]) -> zenoh.Subscriber:
        """Call `callback(key, payload)` on zenoh's thread for each sample (keep it short)."""

        def on_sample(sample: zenoh.Sample) -> None:
            if sample.kind != zenoh.SampleKind.PUT:
                return
            callback(str(sample.key_expr), sample.payload.to_bytes())

        sub = self.session.declare_subscriber(key_expr, on_sample)
        self._entities.append(sub)
        return sub

    def subscribe(
        self,
        key_expr: str,
        model: type[M],
        handler: Callable[[M, str], None],
        on_invalid: Callable[[Invalid], None] | None = None,
    ) -> zenoh.Subscriber:
        """Decode each sample as `model` and call `handler(message, key)` on zenoh's thread.

        Invalid payloads go to `on_invalid` (default: logged), never to the handler."""

        def on_raw(key: str, payload: bytes) -> None:
            try:
                message = decode(model, payload)
            except ValueError as exc:
                bad = Invalid(key, str(exc))
                (on_invalid or _log_invalid)(bad)
                return
            handler(message, key)

        return self.subscribe_raw(key_expr, on_raw)

    # ------------------------------------------------------------------ query
    def queryable_raw(self, key_expr: str, callback: Callable[[zenoh.Query], None]) -> zenoh.Queryable:
        """Call `callback(query)` on zenoh's thread; the callee replies with `reply(query, message)`."""
        q = self.session.declare_queryable(key_expr, callback)
        self._entities.append(q)
        return q

    def get(self, key_expr: str, request: Message, reply_model: type[M], timeout_s: float = 1.0) -> list[M]:
        """Send `request` to the queryables on `key_expr`; the valid replies (invalid ones are logged)."""
        replies = self.session.get(key_expr, payload=request.encode(), timeout=timeout_s)
        out: list[M] = []
        for reply in replies:
            sample = reply.ok
            if sample is None:
                err = reply.err
                log.warning("query %s: error reply: %s", key_expr, err.payload.to_string() if err else "?")
                continue
            try:
                out.append(decode(reply_model, sample.payload.to_bytes()))
            except ValueError as exc:
                _log_invalid(Invalid(str(sample.key_expr), str(exc)))
        return out

    # ------------------------------------------------------------------ liveliness
    def declare_alive(self, key: str) -> zenoh.LivelinessToken:
        """A liveliness token: visible to `alive()` while this session lives."""
        token = self.session.liveliness().declare_token(key)
        self._entities.append(token)
        return token

    def alive(self, key_expr: str, timeout_s: float = 1.0) -> list[str]:
        """Keys of the liveliness tokens currently matching `key_expr`."""
        found = []
        for reply in self.session.liveliness().get(key_expr, timeout=timeout_s):
            if reply.ok is not None:
                found.append(str(reply.ok.key_expr))
        return sorted(found)

    def watch_alive(self, key_expr: str, callback: Callable[[str, bool], None]) -> zenoh.Subscriber:
        """Call `callback(key, alive)` when a matching token appears (True) or goes (False)."""

        def on_sample(sample: zenoh.Sample) -> None:
            callback(str(sample.key_expr), sample.kind == zenoh.SampleKind.PUT)

        sub = self.session.liveliness().declare_subscriber(key_expr, on_sample, history=True)
        self._entities.append(sub)
        return sub

    # ------------------------------------------------------------------ lifecycle
    def close(self) -> None:
        """Undeclare everything and close the session (idempotent)."""
        if self.session.is_closed():
            return
        for entity in reversed(self._entities):
            with contextlib.suppress(Exception):  # already gone with a closing session
                entity.undeclare()
        self._entities.clear()
        self.session.close()

    def __enter__(self) -> Bus:
        return self

    def __exit__(self, *_exc: object) -> None:
        self.close()


def reply(query: zenoh.Query, message: Message) -> None:
    """Answer a query with a message, on the query's own key."""
    query.reply(query.key_expr, message.encode())


def _log_invalid(bad: Invalid) -> None:
    log.warning("dropped %s: %s", bad.key, bad.reason)


def _open_with_retry(config: BusConfig, timeout_s: float) -> zenoh.Session:
    deadline = time.monotonic() + timeout_s
    delay = 0.1
    while True:
        try:
            return zenoh.open(config.to_zenoh())
        except zenoh.ZError as exc:
            if time.monotonic() + delay > deadline:
                where = ", ".join(config.zenoh_connect) or "(no endpoint)"
                raise BusError(
                    f"cannot reach the zenoh router at {where} ({zenoh_reason(exc)}) within {timeout_s:g} s: "
                    "start one with `intercept router`, or set INTERCEPT_ZENOH_CONNECT"
                ) from None
            time.sleep(delay)
            delay = min(delay * 2, 1.0)
