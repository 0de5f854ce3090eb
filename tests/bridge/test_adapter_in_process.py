"""The bridge's adapter, unchanged, on another transport: an in-process byte pipe to the simulator's ARCOS
session and a virtual clock the test advances, with a real bus on a real router.

The adapter sees only `ctx.devices`: here a small fake whose `open_stream` gives a stream whose writes go to
`ArcosSession.receive` and whose `on_data` gets the session's replies and SIPs, stamped with virtual time.
"""

from __future__ import annotations

import math
import threading
from collections.abc import Callable

import pytest

from schemas.messages import Event, EventKind, Odometry, VelocityCommand
from services.bridge import adapter
from services.runtime import Bus, BusConfig, ServiceContext
from services.runtime.clock import VirtualClock
from services.runtime.devices import DeviceError
from sim.arcos_server import ArcosSession
from sim.simulation import Simulation
from tests.support import wait_for

URL = "socket://127.0.0.1:8101"
T0_NS = 1_800_000_000_000_000_000  # virtual time of day at sim time 0
STEP_S = 0.02


class SimStream:
    """A byte stream to one ARCOS session: what the bridge writes reaches the robot at once."""

    def __init__(self, devices: SimDevices, url: str, on_data, on_closed) -> None:
        self.url = url
        self.devices = devices
        self.session = ArcosSession(devices.sim, "r1", source="in-process")
        self.on_data = on_data
        self.closed = False

    def write(self, data: bytes) -> None:
        if self.closed:
            raise DeviceError(f"{self.url} is closed")
        self.devices.deliver(self, self.session.receive(data, self.devices.sim.t_s))

    def set_baud(self, baud: int) -> None:
        pass

    def close(self) -> None:
        if not self.closed:
            self.closed = True
            self.session.close()


class SimDevices:
    """`ctx.devices` for the test: robot r1 of `sim` at `URL`; the robot's bytes reach the bridge on the
    worker thread, either at once (inside the write that brought them) or queued (`ctx.call_soon`)."""

    def __init__(self, sim: Simulation, clock: VirtualClock, at_once: bool) -> None:
        self.sim, self.clock, self.at_once = sim, clock, at_once
        self.ctx: ServiceContext | None = None
        self.streams: list[SimStream] = []
        self.delivered_ns: list[int] = []  # the receipt stamps handed to on_data

    def open_stream(self, url: str, baud: int, on_data, on_closed) -> SimStream:
        if url != URL:
            raise DeviceError(f"cannot open {url}: no robot there")
        stream = SimStream(self, url, on_data, on_closed)
        self.streams.append(stream)
        return stream

    def open_capture(self, *args, **kwargs):
        raise DeviceError("no cameras here")

    def deliver(self, stream: SimStream, data: bytes) -> None:
        if not data or stream.closed:
            return
        stamp = self.clock.now_ns()
        self.delivered_ns.append(stamp)
        if self.at_once:
            stream.on_data(data, stamp)
        else:
            assert self.ctx is not None
            self.ctx.call_soon(lambda: stream.on_data(data, stamp))

    def step(self) -> None:
        """The robot's side of one step: SIPs due."""
        for stream in self.streams:
            if not stream.closed:
                self.deliver(stream, stream.session.expire(self.sim.t_s) + stream.session.poll())


class Listener:
    """Messages the test's own bus session receives (on zenoh's thread)."""

    def __init__(self) -> None:
        self.items: list = []
        self.lock = threading.Lock()

    def __call__(self, msg, _key: str) -> None:
        with self.lock:
            self.items.append(msg)

    def all(self) -> list:
        with self.lock:
            return list(self.items)


@pytest.mark.parametrize("at_once", [False, True], ids=["queued", "at-once"])
def test_bridge_adapter_runs_on_an_in_process_stream_and_a_virtual_clock(
    bus: Bus, router, at_once: bool
) -> None:
    sim = Simulation("paper", seed=1)
    robot = sim.robot("r1")
    x0, y0 = robot.x_m, robot.y_m
    clock = VirtualClock(T0_NS)
    devices = SimDevices(sim, clock, at_once)
    ctx = ServiceContext(
        "bridge", "r1", Bus(BusConfig(zenoh_connect=[router.endpoint])), clock=clock, devices=devices
    )
    devices.ctx = ctx
    odom, events = Listener(), Listener()
    bus.subscribe(bus.keys.odom("r1"), Odometry, odom)
    bus.subscribe(bus.keys.event("*"), Event, events)

    def step() -> None:
        sim.step(STEP_S)
        clock.advance_to(T0_NS + round(sim.t_s * 1e9))
        devices.step()
        ctx.run_pending()
        ctx.run_due_timers()
        ctx.run_pending()

    def run(seconds: float) -> None:
        for _ in range(round(seconds / STEP_S)):
            step()

    def pump_until(done: Callable[[], object], what: str) -> None:
        """Wait (wall clock) for bus traffic, running what it queues, with virtual time standing still."""
        wait_for(lambda: ctx.run_pending() >= 0 and done(), 10.0, what, interval_s=0.01)

    try:
        adapter.start(ctx, adapter.Settings.load("bridge", values={"port": URL, "model": "p3dx"}))
        run(1.0)
        assert robot.open_links == 1 and robot.motors_enabled and robot.sonar_enabled  # handshake done
        wait_for(lambda: any(e.kind == EventKind.ROBOT_OK for e in events.all()), 5.0, "ROBOT_OK")
        wait_for(lambda: len(odom.all()) >= 5, 5.0, "odometry")
        for o in odom.all():  # stamped with the virtual time the SIP's bytes arrived at
            assert T0_NS < o.stamp_ns <= clock.now_ns() and o.stamp_ns in devices.delivered_ns

        # Velocity commands over the bus, 10 per virtual second, for 2 s: the simulated robot drives.
        for _ in range(20):
            seen = ctx.received
            bus.put(
                bus.keys.cmd_vel("r1"),
                VelocityCommand(stamp_ns=clock.now_ns(), robot_id="r1", v_mps=0.3, omega_radps=0.0),
                kind="command",
            )
            pump_until(lambda seen=seen: ctx.received > seen, "the command to reach the bridge")
            run(0.1)
        assert robot.v_mps == pytest.approx(0.3, abs=1e-6)
        wait_for(lambda: odom.all()[-1].v_mps == pytest.approx(0.3, abs=0.03), 5.0, "odometry of the drive")
        assert math.hypot(robot.x_m - x0, robot.y_m - y0) > 0.3  # it went somewhere

        # Commands stop: the bridge stops the robot itself, on virtual time.
        last_cmd_s = sim.t_s - 0.1
        while robot.v_mps != 0.0 and sim.t_s - last_cmd_s < 2.0:
            step()
        print(f"virtual: true velocity zero {(sim.t_s - last_cmd_s) * 1000:.0f} ms after the last command")
        assert 0.5 <= sim.t_s - last_cmd_s <= 0.6
    finally:
        ctx.shutdown()  # the stop: VEL 0, RVEL 0, ENABLE 0, CLOSE 1 (no time passes)
    assert robot.open_links == 0 and not robot.motors_enabled
    assert all(s.closed for s in devices.streams) and len(devices.streams) == 1
