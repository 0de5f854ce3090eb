"""Stop signals a main thread can wait on without missing one."""

from __future__ import annotations

import os
import select
import signal

STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)


class StopSignals:
    """SIGINT/SIGTERM as a pipe the main thread waits on (`wait`), installed in the main thread.

    Not an Event set by a Python handler: Python runs handlers only between the main thread's bytecodes, so a
    signal that lands just before it blocks in `Event.wait()` (a semaphore wait) is not acted on until the
    next signal, and the process ignores SIGTERM. Python's C-level handler instead writes to the wakeup fd at
    once, on whichever thread the signal lands, and a byte already in the pipe makes `select` return.
    """

    def __init__(self) -> None:
        self._read_fd, self._write_fd = os.pipe()
        os.set_blocking(self._write_fd, False)
        self._old_wakeup_fd = signal.set_wakeup_fd(self._write_fd, warn_on_full_buffer=False)
        # The wakeup fd is written only for signals with a Python handler; this one does nothing else (a
        # handler that takes a lock could deadlock against the main thread it interrupts).
        self._old_handlers = {sig: signal.signal(sig, lambda *_: None) for sig in STOP_SIGNALS}

    def wait(self, timeout_s: float | None = None) -> bool:
        """Block until SIGINT/SIGTERM (also one that came before this call) or `timeout_s`; whether one came."""
        readable, _, _ = select.select([self._read_fd], [], [], timeout_s)
        return bool(readable)

    def close(self) -> None:
        """Give back the previous handlers and wakeup fd."""
        for sig, handler in self._old_handlers.items():
            signal.signal(sig, handler)
        signal.set_wakeup_fd(self._old_wakeup_fd)
        os.close(self._read_fd)
        os.close(self._write_fd)
