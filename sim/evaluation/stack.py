"""The bridge's protocol path on a lockstep simulation, for the part evaluations of the localizer, the
mapping store and the navigator (the mission runs the bridge service itself: `mission.py`).

The simulator's SIP bytes, parsed and integrated by the bridge's own parser, decoder and odometry integrator,
out as the Odometry and Sonar messages the bridge publishes. Messages carry sim-time stamps; nothing here
reads a clock.
"""

from __future__ import annotations

from schemas.messages import (
    Odometry,
    Sonar,
)
from schemas.robot_model import RobotModel
from services.bridge.arcos import PacketParser
from services.bridge.core import (
    OdometryIntegrator,
    odometry_message,
    sonar_message,
)
from services.bridge.sip import SipDecoder
from sim.arcos_packets import encode_sip
from sim.robot import SipSnapshot
from sim.simulation import Simulation

#: Sim time 0 is this stamp (any fixed origin works; cores only look at differences).
EPOCH_NS = 1_000_000_000


def stamp_ns(t_s: float) -> int:
    """The bus stamp of sim time `t_s`."""
    return EPOCH_NS + int(round(t_s * 1e9))


class BridgePath:
    """The bridge's protocol path for one simulated robot: the simulator's SIP bytes through the bridge's own
    packet parser, SIP decoder and odometry integrator, out as the Odometry and Sonar messages it publishes."""

    def __init__(self, robot_id: str, model: RobotModel) -> None:
        self.robot_id = robot_id
        self.model = model
        self.parser = PacketParser()
        self.decoder = SipDecoder(model)
        self.integrator = OdometryIntegrator(model)
        self.seq = -1

    def skip_to_now(self, sim: Simulation) -> None:
        """Forget the SIPs sent so far (start listening now)."""
        self.seq = max((snap.seq for snap in sim.snapshots_since(self.robot_id, self.seq)), default=self.seq)

    def messages(self, sim: Simulation) -> list[tuple[Odometry, Sonar | None]]:
        """(odometry, sonar or None) for each SIP the robot sent since the last call, in order."""
        out: list[tuple[Odometry, Sonar | None]] = []
        for snap in sim.snapshots_since(self.robot_id, self.seq):
            self.seq = snap.seq
            stamp = stamp_ns(snap.t_s)
            for packet in self.parser.feed(_sip_bytes(self.model, snap), stamp):
                sip = self.decoder.decode(packet.data)
                odom = odometry_message(self.robot_id, stamp, self.integrator.update(sip), sip)
                out.append((odom, sonar_message(self.robot_id, stamp, sip, self.model.sonar_max_range_m)))
        return out


def _sip_bytes(model: RobotModel, snap: SipSnapshot) -> bytes:
    return encode_sip(
        model,
        snap.odom_x_m,
        snap.odom_y_m,
        snap.odom_theta_rad,
        snap.left_mps,
        snap.right_mps,
        snap.omega_radps,
        snap.left_stall,
        snap.right_stall,
        snap.motors_enabled,
        snap.sonar_enabled,
        snap.estop_pressed,
        snap.battery_v,
        [(r.index, r.range_m) for r in snap.sonar],
    )
