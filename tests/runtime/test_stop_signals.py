"""Stop signals: a SIGTERM is acted on whichever thread it lands on, in the simulator's and the router's main
loops alike."""

from __future__ import annotations

import platform
import signal
import subprocess
import threading
import time

import pytest

from services.runtime.signals import StopSignals
from tests.support import SYS_TGKILL, signal_other_thread


def test_stop_signals_wake_the_waiting_main_thread_when_the_signal_lands_on_another_thread() -> None:
    # What a SIGTERM arriving just before the main thread blocks looks like to it: Python's C handler has run,
    # its Python handler has not. An Event set by that handler would only be seen at the wait's timeout.
    handler_before = signal.getsignal(signal.SIGTERM)
    stop = StopSignals()
    try:
        sender = threading.Thread(
            target=lambda: (time.sleep(0.2), signal.pthread_kill(threading.get_ident(), signal.SIGTERM))
        )
        t0 = time.monotonic()
        sender.start()
        assert stop.wait(timeout_s=5.0)
        assert time.monotonic() - t0 < 2.0
        sender.join(timeout=5.0)
    finally:
        stop.close()
    assert signal.getsignal(signal.SIGTERM) is handler_before


@pytest.mark.skipif(SYS_TGKILL is None, reason=f"tgkill syscall number unknown on {platform.machine()}")
def test_the_router_exits_on_a_sigterm_that_lands_on_one_of_its_threads(router) -> None:
    proc = router.proc
    assert proc is not None
    t0 = time.monotonic()
    signal_other_thread(proc.pid, signal.SIGTERM)
    try:
        proc.wait(timeout=10.0)
    except subprocess.TimeoutExpired:
        pytest.fail("intercept router ignored a SIGTERM taken by one of its threads for 10 s")
    assert time.monotonic() - t0 < 2.0
    assert proc.returncode == 0
