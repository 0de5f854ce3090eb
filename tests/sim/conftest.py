"""Fixtures for the simulator tests: worlds built in code, a lockstep robot session, a served robot."""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass

import pytest

from sim.arcos_server import ArcosTcpServer
from sim.simulation import RealtimeRunner, Simulation
from sim.world import OdometryError, RobotSpec, SonarBehaviour, World


def corridor_world(length_m: float = 40.0, odometry_error: OdometryError | None = None) -> World:
    """A long empty corridor (length × 3 m), one p3dx at its west end facing east, no cameras or people."""
    return World(
        name="corridor",
        prior_map="unused.map.yaml",
        outline=((0.0, 0.0), (length_m, 0.0), (length_m, 3.0), (0.0, 3.0)),
        robots=(
            RobotSpec(
                id="r1",
                model="p3dx",
                start=(1.0, 1.5, 0.0),
                port=8101,
                odometry_error=odometry_error or OdometryError(),
            ),
        ),
    )


def box_world(
    watchdog_ms: int = 2000, sonar: SonarBehaviour | None = None, odometry_error: OdometryError | None = None
) -> World:
    """A 4 × 4 m empty room, robot at (1, 2) facing east (+x), 2.834 m from the east wall's sonar side."""
    return World(
        name="box",
        prior_map="unused.map.yaml",
        outline=((0.0, 0.0), (4.0, 0.0), (4.0, 4.0), (0.0, 4.0)),
        robots=(
            RobotSpec(
                id="r1",
                start=(1.0, 2.0, 0.0),
                watchdog_ms=watchdog_ms,
                sonar=sonar or SonarBehaviour(),
                odometry_error=odometry_error or OdometryError(),
            ),
        ),
    )


@dataclass
class ServedRobot:
    """A world in real time with robot r1 on a free 127.0.0.1 port."""

    sim: Simulation
    runner: RealtimeRunner
    server: ArcosTcpServer

    @property
    def port(self) -> int:
        return self.server.port


@pytest.fixture
def served_robot() -> Iterator[ServedRobot]:
    sim = Simulation("paper", seed=3)
    runner = RealtimeRunner(sim).start()
    server = ArcosTcpServer(sim, "r1", port=0).start()
    yield ServedRobot(sim, runner, server)
    server.stop()
    runner.stop()
