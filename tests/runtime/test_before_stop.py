"""`ctx.before_stop`: work that takes time when a service is asked to stop runs on the worker, with its timers,
before the stop callbacks; bounded by `max_s`; `shutdown()` without the worker loop just begins it."""

from __future__ import annotations

import threading
import time

from services.runtime import Bus, BusConfig, ServiceContext


def _context(router) -> ServiceContext:
    return ServiceContext("test", "stop", Bus(BusConfig(zenoh_connect=[router.endpoint])))


def test_worker_runs_timers_until_the_before_stop_work_is_done_then_the_stop_callbacks(router) -> None:
    ctx = _context(router)
    seen: list[tuple[str, float]] = []
    worker = threading.current_thread()
    state = {"steps_left": None}

    def tick() -> None:
        if state["steps_left"]:
            state["steps_left"] -= 1
            seen.append(("step", time.monotonic()))

    def begin() -> None:
        assert threading.current_thread() is worker
        state["steps_left"] = 5
        seen.append(("begin", time.monotonic()))

    ctx.every(0.02, tick)
    ctx.before_stop(begin, lambda: state["steps_left"] == 0, max_s=2.0)
    ctx.on_stop(lambda: seen.append(("on_stop", time.monotonic())))
    threading.Timer(0.1, ctx.stop).start()
    ctx.spin()
    assert [name for name, _ in seen] == ["begin"] + ["step"] * 5 + ["on_stop"]
    assert 0.08 <= seen[-1][1] - seen[0][1] <= 0.5  # five 20 ms ticks after the stop was asked


def test_before_stop_work_that_never_ends_is_cut_off_after_max_s(router) -> None:
    ctx = _context(router)
    began: list[float] = []
    ctx.before_stop(lambda: began.append(time.monotonic()), lambda: False, max_s=0.3)
    ctx.on_stop(lambda: began.append(time.monotonic()))
    ctx.stop()
    ctx.spin()
    assert len(began) == 2 and 0.3 <= began[1] - began[0] <= 0.8


def test_shutdown_without_the_worker_loop_begins_the_work_and_goes_on(router) -> None:
    ctx = _context(router)
    order: list[str] = []
    ctx.before_stop(lambda: order.append("begin"), lambda: False, max_s=5.0)
    ctx.on_stop(lambda: order.append("on_stop"))
    t = time.monotonic()
    ctx.shutdown()
    assert order == ["begin", "on_stop"] and time.monotonic() - t < 1.0
