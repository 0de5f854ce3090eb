"""The services' cores wired to a lockstep simulation, exactly as the bus would wire them.

A robot's stack is its bridge (the ARCOS protocol path: the simulator's SIP bytes, parsed and integrated by
the bridge's own parser, decoder and odometry integrator), its localizer and its navigator. A camera's
stack is the simulator's renderer feeding the detector core. The mapping store core is shared. Messages
carry sim-time stamps; nothing here reads a clock.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from schemas.messages import (
    Detections,
    LookupReply,
    LookupRequest,
    Odometry,
    PoseEstimate,
    Sonar,
    Target,
)
from schemas.prior_map import PriorMap
from schemas.robot_model import RobotModel, robot_model
from services.bridge.arcos import PacketParser
from services.bridge.core import (
    OdometryIntegrator,
    clamp_velocity,
    odometry_message,
    sonar_message,
    velocity_limits,
)
from services.bridge.sip import SipDecoder
from services.detector.core import DetectorConfig, DetectorCore
from services.localizer.localizer import Localizer, make_caster
from services.localizer.particle_filter import profile_config
from services.localizer.raycast import Caster
from services.mapstore.core import MapStore
from services.navigator.core import NavEvent, NavigatorConfig, NavigatorCore, StepResult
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


class RobotStack:
    """One robot: bridge protocol path, localizer and navigator."""

    def __init__(
        self,
        robot_id: str,
        model_name: str,
        prior_map: PriorMap,
        profile: str,
        seed: int,
        wander: str = "explore",
        cache_dir: str | None = None,
        caster: Caster | None = None,
    ) -> None:
        self.robot_id = robot_id
        self.model: RobotModel = robot_model(model_name)
        self.bridge = BridgePath(robot_id, self.model)
        self.limits = velocity_limits(self.model, 1.0, math.radians(100))  # the bridge's default limits
        self.localizer = Localizer(
            prior_map,
            self.model,
            profile_config(profile),
            robot_id,
            seed=seed,
            cache_dir=cache_dir,
            caster=caster,
        )
        self.navigator = NavigatorCore(
            prior_map,
            self.model,
            NavigatorConfig(robot_id=robot_id, wander=wander, seed=seed),  # type: ignore[arg-type]
        )
        self.last_pose: PoseEstimate | None = None
        self.last_odom: Odometry | None = None
        self.events: list[NavEvent] = []
        self.converged_at_s: float | None = None

    def sense(self, sim: Simulation) -> list[Odometry | PoseEstimate]:
        """Take the robot's new SIPs through the protocol path into the localizer and navigator; returns
        the odometry and pose messages the bus would carry (in order)."""
        out: list[Odometry | PoseEstimate] = []
        for odom, sonar in self.bridge.messages(sim):
            self.last_odom = odom
            out.append(odom)
            self.localizer.on_odometry(odom)
            self.navigator.on_odom(odom)
            if sonar is None:
                continue
            self.navigator.on_sonar(sonar)
            estimate, _notices = self.localizer.on_sonar(sonar)
            if estimate is not None:
                self.last_pose = estimate
                self.navigator.on_pose(estimate)
                if estimate.converged and self.converged_at_s is None:
                    self.converged_at_s = (estimate.stamp_ns - EPOCH_NS) / 1e9
                out.append(estimate)
        return out

    def act(self, sim: Simulation, t_s: float, store: MapStore | None = None) -> StepResult:
        """One navigator step; its command goes to the robot clamped as the bridge clamps it, and the
        mapping store (when given) answers the lookups it asks."""
        result = self.navigator.step(stamp_ns(t_s))
        v, w = clamp_velocity(result.command.v_mps, result.command.omega_radps, self.limits)
        sim.set_command(self.robot_id, v, w)
        self.events.extend(result.events)
        for target, request in result.lookups:
            self.navigator.on_lookup_reply(target, None if store is None else store.lookup(request))
        return result

    def target(self, target: Target, store: MapStore) -> None:
        """Hand a target to the navigator; answer its lookup from the mapping store."""
        request = self.navigator.on_target(target)
        if request is not None:
            self.navigator.on_lookup_reply(target, store.lookup(request))

    def probe_tables(self, store: MapStore, cams: list[str], t_s: float, n: int = 4) -> None:
        """Ask the cameras' tables about visited ground points (what the adapter does every few seconds)."""
        for xy in self.navigator.table_probes(n):
            for cam in cams:
                req = LookupRequest(stamp_ns=stamp_ns(t_s), cam_id=cam, direction="ground_to_pixel", point=xy)
                reply = store.lookup(req)
                self.navigator.on_table_answer(xy, reply.known, reply.seen)


def shared_casters(
    prior_map: PriorMap, model_names: list[str], profile: str, cache_dir: str | None
) -> dict[str, Caster]:
    """One ray caster per robot model (robots of one model share its range table; built or loaded once)."""
    config = profile_config(profile)
    return {
        name: make_caster(prior_map, robot_model(name), config, cache_dir)
        for name in dict.fromkeys(model_names)
    }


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


@dataclass
class CameraStack:
    """One camera: the simulator's renderer feeding the detector core."""

    cam_id: str
    detector: DetectorCore
    period_s: float
    next_t_s: float = 0.0
    seq: int = 0
    last: Detections | None = None

    @classmethod
    def build(cls, cam_id: str, robot_ids: tuple[str, ...], fps: float) -> CameraStack:
        """A camera's detector configured as the service's defaults configure it."""
        return cls(cam_id, DetectorCore(DetectorConfig(cam_id=cam_id, robot_ids=robot_ids)), 1.0 / fps)

    def due(self, t_s: float) -> bool:
        """Whether a frame is due at sim time `t_s`."""
        return t_s + 1e-9 >= self.next_t_s

    def frame(self, sim: Simulation, store: MapStore, poses: dict[str, PoseEstimate]):  # noqa: ANN201
        """Render, detect (with the mapping store's predicted robot pixels); the render and the detections."""
        self.next_t_s += self.period_s
        render = sim.render(self.cam_id)
        stamp = stamp_ns(sim.t_s)
        predictions = {}
        for rid, pose in poses.items():
            req = LookupRequest(
                stamp_ns=stamp,
                cam_id=self.cam_id,
                direction="ground_to_pixel",
                point=(pose.x_m, pose.y_m),
                robot_heading_rad=pose.theta_rad,
                robot_id=rid,
            )
            reply: LookupReply = store.lookup(req)
            if reply.known and reply.point is not None:
                predictions[rid] = (reply.point, float(reply.uncertainty or 20.0))
        result = self.detector.step(render.image_bgr, stamp, self.seq, predictions)
        self.seq += 1
        self.last = result.detections
        return render, result.detections


def nearest_label_pixel(
    labels: np.ndarray, label: int, near: tuple[float, float], within_px: float | None = None
) -> float:
    """Distance (px) from `near` to the closest pixel carrying `label`; inf if none (or none within
    `within_px`, which searches only the window around `near`)."""
    u0 = v0 = 0
    if within_px is not None:
        r = int(math.ceil(within_px))
        cu, cv = int(round(near[0])), int(round(near[1]))
        u0, v0 = max(cu - r, 0), max(cv - r, 0)
        labels = labels[v0 : max(cv + r + 1, 0), u0 : max(cu + r + 1, 0)]
    vs, us = np.nonzero(labels == label)
    if len(us) == 0:
        return math.inf
    d = float(np.min(np.hypot(us + u0 - near[0], vs + v0 - near[1])))
    return d if within_px is None or d <= within_px else math.inf
