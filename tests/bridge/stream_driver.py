"""A driver for the bridge's sans-IO link over a real byte stream: the runtime's `SerialStream` (pyserial,
its own reader thread) with the test's thread as the worker, on the wall clock, without a bus.

`SerialStream` asks its context only for `clock` and `call_soon`; this driver is that context: the stream's
callbacks queue here and `run` performs them, polling the link every 20 ms as the bridge's control tick does.
"""

from __future__ import annotations

import contextlib
import queue
import time
from collections.abc import Callable

from services.bridge.actions import Action, Close, Open, SetBaud, Write
from services.bridge.link import ArcosLink
from services.runtime.clock import WallClock
from services.runtime.devices import DeviceError, SerialStream


class StreamDriver:
    """Performs `link`'s actions on real streams; `log` keeps every action."""

    def __init__(self, link: ArcosLink, tick_s: float = 0.02) -> None:
        self.link = link
        self.tick_s = tick_s
        self.clock = WallClock()
        self.stream: SerialStream | None = None
        self.log: list[Action] = []
        self._queue: queue.Queue[Callable[[], None]] = queue.Queue()
        self._stream_id = 0

    def call_soon(self, fn: Callable[[], None]) -> None:
        """What the stream's reader thread hands over."""
        self._queue.put(fn)

    def perform(self, actions: list[Action]) -> None:
        """Carry out the link's actions in order."""
        for action in actions:
            self.log.append(action)
            now = self.clock.now_ns()
            if isinstance(action, Open):
                self._stream_id += 1
                sid = self._stream_id
                try:
                    self.stream = SerialStream(
                        self,  # type: ignore[arg-type]  # the two things a stream asks of its context
                        action.url,
                        action.baud,
                        lambda data, t, sid=sid: self._stale(sid) or self.perform(self.link.feed(data, t)),
                        lambda reason, sid=sid: self._stale(sid) or self._closed(reason),
                    )
                except DeviceError as exc:
                    self.perform(self.link.open_failed(str(exc), now))
                else:
                    self.perform(self.link.opened(now))
            elif isinstance(action, Write) and self.stream is not None:
                try:
                    self.stream.write(action.data)
                except DeviceError as exc:
                    self.stream.close()
                    self.stream = None
                    self.perform(self.link.stream_failed(str(exc), now))
            elif isinstance(action, SetBaud) and self.stream is not None:
                self.stream.set_baud(action.baud)
            elif isinstance(action, Close) and self.stream is not None:
                self.stream.close()
                self.stream = None
                self._stream_id += 1

    def _stale(self, sid: int) -> bool:
        return sid != self._stream_id

    def _closed(self, reason: str) -> None:
        self.stream = None
        self._stream_id += 1
        self.perform(self.link.stream_failed(reason, self.clock.now_ns()))

    def run_until(self, done: Callable[[], object], max_s: float) -> None:
        """Run the stream's callbacks and the link's ticks until `done()`; fails after `max_s`."""
        deadline = time.monotonic() + max_s
        next_tick = time.monotonic()
        while not done():
            now = time.monotonic()
            if now > deadline:
                raise AssertionError(f"not done after {max_s} s; last actions {self.log[-5:]}")
            with contextlib.suppress(queue.Empty):
                self._queue.get(timeout=max(0.0, next_tick - now))()
            if time.monotonic() >= next_tick:
                next_tick += self.tick_s
                self.perform(self.link.poll(self.clock.now_ns()))

    def run(self, seconds: float) -> None:
        """Run for `seconds`."""
        end = time.monotonic() + seconds
        self.run_until(lambda: time.monotonic() >= end, seconds + 1.0)

    def of(self, kind: type) -> list:
        """The actions of one kind, in order."""
        return [a for a in self.log if isinstance(a, kind)]
