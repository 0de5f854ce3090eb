"""The clock a service's context reads: the host's clocks live, a virtual clock in lockstep evaluation.

Adapters take time only from their context (`ctx.now_ns()`, timers); cores take it from message stamps. So the
same adapter runs on the wall clock on a site and on a clock the simulator advances in lockstep evaluation.
"""

from __future__ import annotations

import time
from typing import Protocol


class Clock(Protocol):
    """What a service's context asks of a clock."""

    def now_ns(self) -> int:
        """Time of day in ns (stamps taken at receipt)."""
        ...

    def monotonic_s(self) -> float:
        """Seconds on a clock that never jumps (timers, ages, rate limits)."""
        ...


class WallClock:
    """The host's clocks."""

    def now_ns(self) -> int:
        """`time.time_ns()`."""
        return time.time_ns()

    def monotonic_s(self) -> float:
        """`time.monotonic()`."""
        return time.monotonic()


class VirtualClock:
    """A clock that moves only when told to; time of day and monotonic time are the same count."""

    def __init__(self, start_ns: int = 0) -> None:
        self._now_ns = start_ns

    def now_ns(self) -> int:
        """The current virtual time in ns."""
        return self._now_ns

    def monotonic_s(self) -> float:
        """The current virtual time in s."""
        return self._now_ns / 1e9

    def advance_to(self, t_ns: int) -> None:
        """Move to `t_ns` (never backwards)."""
        if t_ns < self._now_ns:
            raise ValueError(f"a virtual clock does not go back ({t_ns} < {self._now_ns})")
        self._now_ns = t_ns
