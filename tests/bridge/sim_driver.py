"""A driver for the bridge's sans-IO link in tests: the simulator's ARCOS session on the sim clock, no I/O.

`SimDriver.step()` advances the simulation one physics step (20 ms), hands the robot's bytes to the link
(`feed`) and lets time pass (`poll`); the link's actions are performed at once: `Write` goes to the
session's `receive`, `Open` starts a new session (a new TCP client), `Close` ends it. Everything the link
did is kept in `log` as (sim time s, action), and every packet written in `sent` as (sim time s, type, data).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

from services.bridge import arcos
from services.bridge.actions import Action, Close, Open, SetBaud, Write
from services.bridge.link import ArcosLink
from sim.arcos_server import ArcosSession
from sim.simulation import Simulation

T0_NS = 1_700_000_000_000_000_000  # the link's clock: a time of day, sim time 0 at T0_NS


@dataclass
class SimDriver:
    """The link `link` connected to robot `robot_id` of `sim` through an in-process ARCOS session."""

    sim: Simulation
    link: ArcosLink
    robot_id: str = "r1"
    mute: bool = False  # the robot hears nothing (a dead line)
    open_error: str | None = None  # `Open` fails with this reason
    robot_filter: Callable[[bytes], bytes] | None = None  # rewrites what the robot sends
    chunk: int = 0  # > 0: the robot's bytes reach the link this many at a time
    session: ArcosSession | None = None
    log: list[tuple[float, Action]] = field(default_factory=list)
    sent: list[tuple[float, int, bytes]] = field(default_factory=list)
    _rx: bytearray = field(default_factory=bytearray)
    _writes: arcos.PacketParser = field(default_factory=arcos.PacketParser)

    @property
    def t_s(self) -> float:
        return self.sim.t_s

    def now_ns(self) -> int:
        return T0_NS + round(self.sim.t_s * 1e9)

    def apply(self, actions: list[Action]) -> None:
        """Perform the link's actions in order."""
        for action in actions:
            self.log.append((self.t_s, action))
            if isinstance(action, Open):
                if self.open_error is not None:
                    self.apply(self.link.open_failed(self.open_error, self.now_ns()))
                    continue
                if self.session is None:
                    self.session = ArcosSession(self.sim, self.robot_id, source="test")
                self._rx.clear()
                self.apply(self.link.opened(self.now_ns()))
            elif isinstance(action, Write):
                for p in self._writes.feed(action.data):
                    self.sent.append((self.t_s, p.ptype, p.data))
                if self.session is not None and not self.mute:
                    self._rx += self.session.receive(action.data, self.t_s)
            elif isinstance(action, Close):
                self.cut()
            elif isinstance(action, SetBaud):
                pass  # an in-process pipe has no line rate

    def cut(self) -> None:
        """The connection ends (as a TCP server sees its client go): the robot stops, the session is over."""
        if self.session is not None:
            self.session.close()
            self.session = None
        self._rx.clear()

    def open_robot_elsewhere(self) -> None:
        """A client that vanished left the robot open: the next connection finds SIPs flowing."""
        self.session = ArcosSession(self.sim, self.robot_id, source="earlier client")
        for packet in (arcos.com(0), arcos.com(1), arcos.com(2), arcos.com_int(arcos.OPEN, 1)):
            self.session.receive(packet, self.t_s)

    def step(self, dt_s: float = 0.02) -> None:
        """One step of the world, then the robot's bytes to the link, then time to the link."""
        self.sim.step(dt_s)
        if self.session is not None and not self.mute:
            self._rx += self.session.expire(self.t_s)
            self._rx += self.session.poll()
        if self._rx:
            data = bytes(self._rx)
            self._rx.clear()
            if self.robot_filter is not None:
                data = self.robot_filter(data)
            size = self.chunk or len(data) or 1
            for i in range(0, len(data), size):
                self.apply(self.link.feed(data[i : i + size], self.now_ns()))
        self.apply(self.link.poll(self.now_ns()))

    def run(self, seconds: float) -> None:
        """Step for `seconds` of sim time."""
        end = self.t_s + seconds - 1e-9
        while self.t_s < end:
            self.step()

    def run_until(self, done: Callable[[], object], max_s: float) -> float:
        """Step until `done()` is true; the sim time it took. Fails after `max_s`."""
        start = self.t_s
        while not done():
            if self.t_s - start > max_s:
                raise AssertionError(f"not done after {max_s} s of sim time; last actions {self.log[-5:]}")
            self.step()
        return self.t_s - start

    def actions(self, kind: type, since_s: float = -1.0) -> list[tuple[float, Action]]:
        """The (time, action) of one kind since `since_s`."""
        return [(t, a) for t, a in self.log if isinstance(a, kind) and t >= since_s]

    def sent_since(self, since_s: float) -> list[tuple[float, int, bytes]]:
        """The (time, type, data) of the packets written since `since_s`."""
        return [s for s in self.sent if s[0] >= since_s]
