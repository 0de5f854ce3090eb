"""Fixtures for the bridge tests: the simulator's robot served over TCP and over a pseudo-terminal."""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass, field

import pytest

from sim.arcos_server import ArcosPtyServer, ArcosTcpServer
from sim.simulation import RealtimeRunner, Simulation

ROBOT = "r1"


@dataclass
class SimRobot:
    """The `paper` world in real time with robot r1 on a free TCP port and on a pty."""

    sim: Simulation
    runner: RealtimeRunner
    tcp: ArcosTcpServer
    pty: ArcosPtyServer
    _stopped: list = field(default_factory=list)

    @property
    def tcp_url(self) -> str:
        return f"socket://127.0.0.1:{self.tcp.port}"

    def url(self, transport: str) -> str:
        """The pyserial URL/device for `tcp` or `pty`."""
        return self.tcp_url if transport == "tcp" else self.pty.device_path

    @property
    def true_v_mps(self) -> float:
        with self.sim.lock:
            return self.sim.robot(ROBOT).v_mps

    def freeze(self) -> None:
        """Stop the physics clock: the link stays up but no SIP is due any more."""
        self.runner.stop()

    def unfreeze(self) -> None:
        self.runner = RealtimeRunner(self.sim).start()

    def stop_tcp(self) -> int:
        """Close the TCP port and its client; returns the port number, to reopen it later."""
        port = self.tcp.port
        self.tcp.stop()
        self._stopped.append(self.tcp)
        return port

    def start_tcp(self, port: int) -> None:
        """Serve the robot on another (or the same, reopened) TCP port."""
        self._stopped.append(self.tcp)
        self.tcp = ArcosTcpServer(self.sim, ROBOT, port=port).start()

    def close(self) -> None:
        self.runner.stop()
        for server in {id(s): s for s in [*self._stopped, self.tcp]}.values():
            server.stop()
        self.pty.stop()


@pytest.fixture
def sim_robot() -> Iterator[SimRobot]:
    sim = Simulation("paper", seed=1)
    runner = RealtimeRunner(sim).start()
    tcp = ArcosTcpServer(sim, ROBOT, port=0).start()
    pty = ArcosPtyServer(sim, ROBOT).start()
    robot = SimRobot(sim, runner, tcp, pty)
    yield robot
    robot.close()
