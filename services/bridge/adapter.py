"""The bridge service: `intercept service bridge --id r1 --config FILE` (`model`, the robot's parameter
file, is required).

Publishes Odometry on `robot/<id>/odom` and Sonar on `robot/<id>/sonar` from each SIP, stamped at receipt;
drives the robot from `robot/<id>/cmd_vel`, stops it when commands stop, obeys `robot/<id>/estop` and
`robot/all/estop`; raises ROBOT_FAULT / ROBOT_OK / ESTOP events.

Everything runs on the service's worker thread. The byte stream comes from `ctx.devices` (a pyserial port
live); its bytes, the control tick and the bus inputs drive the sans-IO link (link.py), whose actions this
module performs, and the pure core (core.py) decides what to publish and send. Time comes only from the
context: receipt stamps of the bytes, `ctx.now_ns()` at a tick.
"""

from __future__ import annotations

import math
from collections import deque
from typing import Literal

from pydantic import Field

from schemas.messages import EStop, EventKind, Odometry, Sonar, VelocityCommand
from schemas.robot_model import robot_model
from services.bridge import arcos, core
from services.bridge.actions import (
    Action,
    Close,
    Connected,
    ConnectFailed,
    Handshake,
    Lost,
    Note,
    Open,
    Packets,
    SetBaud,
    Write,
)
from services.bridge.link import ArcosLink
from services.bridge.sip import SipDecoder, SipError, parse_config
from services.runtime import ServiceContext, ServiceSettings
from services.runtime.defaults import default_of
from services.runtime.devices import ByteStream, DeviceError, is_serial_device

SERVICE = "bridge"


class Settings(ServiceSettings):
    """Bridge settings: the robot's port and parameter file, command limits, timeouts, reconnecting."""

    port: str = Field(
        default="socket://127.0.0.1:8101",
        description="pyserial URL or device: /dev/ttyUSB0, socket://host:port",
    )
    model: str = Field(
        description="robot parameter file: a name in deploy/robots (p3dx) or a path; conversion factors, "
        "sonar table, limits",
        json_schema_extra={"file": "robot_model"},
    )
    robot_id: str | None = Field(default=None, description="the robot's id on the bus; null: the instance id")
    baud: int = Field(
        default=default_of(ArcosLink, "baud"),
        gt=0,
        description="serial devices only: the rate to connect at",
        json_schema_extra={"unit": "baud"},
    )
    switch_baud: int | None = Field(
        default=default_of(ArcosLink, "switch_baud"),
        gt=0,
        description="serial devices only: after connecting at baud, HOSTBAUD to this rate if CONFIG says "
        "autobaud = 2 (as ARIA does), back to baud if no packet comes at it; null: stay at baud",
        json_schema_extra={"unit": "baud"},
    )
    max_v_mps: float = Field(
        default=1.0,
        gt=0,
        description="clamp on commanded speed (the tightest of this, the model's and CONFIG's is used)",
        json_schema_extra={"unit": "m/s"},
    )
    max_omega_radps: float = Field(
        default=math.radians(100),
        gt=0,
        description="clamp on commanded turn rate (the tightest of this, the model's and CONFIG's is used)",
        json_schema_extra={"unit": "rad/s"},
    )
    cmd_timeout_s: float = Field(
        default=default_of(core.CommandGate, "timeout_ns") / 1e9,
        gt=0,
        description="stop the robot when no command came for this long",
        json_schema_extra={"unit": "s"},
    )
    link_timeout_s: float = Field(
        default=default_of(core.LinkWatch, "timeout_ns") / 1e9,
        gt=0,
        description="the link is lost when no SIP came for this long",
        json_schema_extra={"unit": "s"},
    )
    drive: Literal["vel_rvel", "vel2"] = Field(
        default=default_of(core.CommandSchedule, "mode"),
        description="VEL (mm/s) + RVEL (deg/s), or VEL2 (wheel speeds in 20 mm/s units)",
    )
    hard_stop: bool = Field(
        default=default_of(core.CommandSchedule, "hard_stop"),
        description="a timeout or e-stop stop sends ESTOP (55, no deceleration ramp) before the zero velocities",
    )
    control_period_s: float = Field(
        default=0.02,
        gt=0,
        description="control tick: command timeout, link watch, refresh",
        json_schema_extra={"unit": "s"},
    )
    config_timeout_s: float = Field(
        default=default_of(ArcosLink, "config_timeout_s"),
        ge=0,
        description="how long to wait for CONFIG after connecting before going on without it",
        json_schema_extra={"unit": "s"},
    )
    backoff_initial_s: float = Field(
        default=default_of(ArcosLink, "backoff_initial_s"),
        gt=0,
        description="first wait before reconnecting (it doubles on each failed try)",
        json_schema_extra={"unit": "s"},
    )
    backoff_max_s: float = Field(
        default=default_of(ArcosLink, "backoff_max_s"),
        gt=0,
        description="longest wait before reconnecting",
        json_schema_extra={"unit": "s"},
    )


class Bridge:
    """The worker-thread side of the bridge: everything here runs on the service's one worker thread."""

    def __init__(self, ctx: ServiceContext, settings: Settings) -> None:
        self.ctx = ctx
        self.settings = settings
        self.model = robot_model(settings.model)
        self.decoder = SipDecoder(self.model)
        self.robot_id = settings.robot_id or ctx.instance_id
        self.source = settings.port
        self.odom_pub = ctx.publisher(ctx.keys.odom(self.robot_id), Odometry)
        self.sonar_pub = ctx.publisher(ctx.keys.sonar(self.robot_id), Sonar)
        self.gate = core.CommandGate(
            core.velocity_limits(self.model, settings.max_v_mps, settings.max_omega_radps),
            timeout_ns=int(settings.cmd_timeout_s * 1e9),
        )
        self.schedule = core.CommandSchedule(self.model, mode=settings.drive, hard_stop=settings.hard_stop)
        self.odometry = core.OdometryIntegrator(self.model)
        self.watch = core.LinkWatch(timeout_ns=int(settings.link_timeout_s * 1e9))
        self.connected = False
        self.fault_raised = False
        self.robot_estop = False
        self.enable_pending = False
        self.awaiting_first_sip = False
        self.connect_text = ""
        self.link = ArcosLink(
            settings.port,
            serial=is_serial_device(settings.port),
            baud=settings.baud,
            switch_baud=settings.switch_baud,
            config_timeout_s=settings.config_timeout_s,
            backoff_initial_s=settings.backoff_initial_s,
            backoff_max_s=settings.backoff_max_s,
        )
        self.stream: ByteStream | None = None
        self._stream_id = 0  # which stream a callback belongs to: a closed stream's late bytes are ignored
        self._actions: deque[Action] = deque()
        self._performing = False
        self._stopping = False

    # ------------------------------------------------------------------ the link's actions
    def perform(self, actions: list[Action]) -> None:
        """Carry out the link's actions in order. Actions that arise meanwhile (bytes a write brought back
        at once, a failed write) queue behind those already asked for."""
        self._actions.extend(actions)
        if self._performing:
            return
        self._performing = True
        try:
            while self._actions:
                self._perform(self._actions.popleft())
        finally:
            self._performing = False

    def _perform(self, action: Action) -> None:
        if isinstance(action, Write):
            if self.stream is None:
                return
            try:
                self.stream.write(action.data)
            except DeviceError as exc:
                self._stream_broke(str(exc))
        elif isinstance(action, Packets):
            self.on_packets(action.packets, action.received_ns, action.drops)
        elif isinstance(action, Open):
            self._open(action)
        elif isinstance(action, SetBaud):
            if self.stream is None:
                return
            try:
                self.stream.set_baud(action.baud)
            except (DeviceError, OSError) as exc:
                self._stream_broke(f"cannot set {action.baud} baud: {exc}")
        elif isinstance(action, Close):
            self._close_stream()
        elif isinstance(action, Connected):
            self.on_connected(action.handshake)
        elif isinstance(action, Lost):
            self.on_lost(action.reason)
        elif isinstance(action, ConnectFailed):
            self.on_connect_failed(action.reason)
        elif isinstance(action, Note):
            (self.ctx.log.warning if action.level == "warning" else self.ctx.log.info)("%s", action.text)

    def _open(self, action: Open) -> None:
        self._stream_id += 1
        sid = self._stream_id
        try:
            self.stream = self.ctx.devices.open_stream(
                action.url,
                action.baud,
                lambda data, received_ns: self._on_data(sid, data, received_ns),
                lambda reason: self._on_closed(sid, reason),
            )
        except DeviceError as exc:
            self.perform(self.link.open_failed(str(exc), self.ctx.now_ns()))
            return
        self.perform(self.link.opened(self.ctx.now_ns()))

    def _close_stream(self) -> None:
        stream, self.stream = self.stream, None
        self._stream_id += 1
        if stream is not None:
            stream.close()

    def _stream_broke(self, reason: str) -> None:
        # What was asked for the broken stream goes nowhere; the outcomes already decided still count.
        kept = [a for a in self._actions if not isinstance(a, Write | SetBaud)]
        self._actions.clear()
        self._actions.extend(kept)
        self._close_stream()
        self.perform(self.link.stream_failed(reason, self.ctx.now_ns()))

    def _on_data(self, sid: int, data: bytes, received_ns: int) -> None:
        if sid == self._stream_id:
            self.perform(self.link.feed(data, received_ns))

    def _on_closed(self, sid: int, reason: str) -> None:
        if sid == self._stream_id:
            self.stream = None
            self._stream_id += 1
            self.perform(self.link.stream_failed(reason, self.ctx.now_ns()))

    # ------------------------------------------------------------------ link events
    def on_connected(self, hs: Handshake) -> None:
        """A handshake completed."""
        now = self.ctx.now_ns()
        self.connected = True
        self.watch.start(now)
        self.schedule.reset()
        self.odometry.rebase()
        if hs.config is not None:
            self.gate.set_limits(
                core.velocity_limits(
                    self.model, self.settings.max_v_mps, self.settings.max_omega_radps, hs.config
                )
            )
        if hs.subclass != self.model.subclass:
            self.ctx.log.warning(
                "robot says it is a %r but the bridge uses the %r parameter file",
                hs.subclass,
                self.model.name,
            )
        config = "with CONFIG" if hs.config else "no CONFIG"
        self.connect_text = (
            f"connected to {hs.name} ({hs.robot_class} {hs.subclass}) on {self.source}, {config}"
        )
        self.awaiting_first_sip = True
        self.ctx.log.info("%s; waiting for the first SIP", self.connect_text)

    def on_packets(self, packets: list[arcos.Packet], received_ns: int, drops: list[str]) -> None:
        """Packets from the link, received at `received_ns`."""
        for reason in drops:
            self.ctx.count_drop(self.source, reason)
        if not self.connected:
            return  # the link was declared lost: these are stale
        for packet in packets:
            if packet.ptype in arcos.SIP_TYPES:
                self.on_sip(packet.data, packet.stamp_ns if packet.stamp_ns is not None else received_ns)
            elif packet.ptype == arcos.CONFIG_TYPE:
                try:
                    cfg = parse_config(packet.data)
                except SipError as exc:
                    self.ctx.count_drop(self.source, f"CONFIG: {exc}")
                    continue
                limits = core.velocity_limits(
                    self.model, self.settings.max_v_mps, self.settings.max_omega_radps, cfg
                )
                self.gate.set_limits(limits)
            elif packet.ptype in arcos.RESET_TYPES:
                self.declare_lost(f"robot reset (packet type 0x{packet.ptype:02X})")
                return

    def on_sip(self, data: bytes, received_ns: int) -> None:
        """One SIP: odometry and sonar out, stamped at receipt."""
        try:
            sip = self.decoder.decode(data)
        except SipError as exc:
            self.ctx.count_drop(self.source, f"SIP: {exc}")
            return
        self.watch.sip(received_ns)
        if self.awaiting_first_sip:  # the link is up once SIPs flow, not merely after the handshake
            self.awaiting_first_sip = False
            self.fault_raised = False
            self.ctx.set_status("ok", self.connect_text)
            self.ctx.event(EventKind.ROBOT_OK, self.connect_text, robot_id=self.robot_id)
        pose = self.odometry.update(sip)
        self.odom_pub.put(core.odometry_message(self.robot_id, received_ns, pose, sip))
        sonar = core.sonar_message(self.robot_id, received_ns, sip, self.model.sonar_max_range_m)
        if sonar is not None:
            self.sonar_pub.put(sonar)
        if sip.estop_pressed != self.robot_estop:
            self.robot_estop = sip.estop_pressed
            state = "pressed" if sip.estop_pressed else "released"
            self.ctx.event(
                EventKind.ESTOP,
                f"robot {self.robot_id}: its own e-stop button {state}",
                severity="alarm" if sip.estop_pressed else "info",
                robot_id=self.robot_id,
            )

    def declare_lost(self, reason: str) -> None:
        """Give the link up (it closes cleanly and reconnects); `on_lost` follows."""
        self.connected = False  # from now on, packets already on their way are stale
        self.perform(self.link.drop(reason, self.ctx.now_ns()))

    def on_lost(self, reason: str) -> None:
        """The link is lost (it reconnects): stop publishing, raise a fault once per outage."""
        self.connected = False
        if not self.fault_raised:
            self.fault_raised = True
            text = f"lost robot on {self.source}: {reason}; reconnecting"[:1000]
            self.ctx.set_status("fault", text)
            self.ctx.event(EventKind.ROBOT_FAULT, text, severity="alarm", robot_id=self.robot_id)

    def on_connect_failed(self, reason: str) -> None:
        """A connection attempt failed (the link retries with backoff)."""
        if not self.fault_raised:
            self.fault_raised = True
            self.ctx.set_status("fault", reason)
            self.ctx.event(EventKind.ROBOT_FAULT, reason[:1000], severity="alarm", robot_id=self.robot_id)
        else:
            self.ctx.log.debug("connect failed: %s", reason)

    # ------------------------------------------------------------------ bus inputs
    def on_cmd_vel(self, msg: VelocityCommand, key: str) -> None:
        """A velocity command; applied at the next tick (which runs at once)."""
        if msg.robot_id != self.robot_id:
            self.ctx.count_drop(
                key, f"command for robot {msg.robot_id!r}, this bridge drives {self.robot_id!r}"
            )
            return
        self.gate.command(msg.v_mps, msg.omega_radps, self.ctx.now_ns())
        self.tick()

    def on_estop(self, msg: EStop, key: str) -> None:
        """An e-stop (engaged latches; engaged=false clears)."""
        if msg.robot_id not in ("*", self.robot_id):
            self.ctx.count_drop(key, f"e-stop for robot {msg.robot_id!r}")
            return
        if not self.gate.estop(msg.engaged, msg.source):
            return
        if msg.engaged:
            text = f"e-stop engaged by {msg.source}" + (f": {msg.reason}" if msg.reason else "")
            self.ctx.event(EventKind.ESTOP, text, severity="alarm", robot_id=self.robot_id)
        else:
            self.enable_pending = True
            self.ctx.event(EventKind.ESTOP, f"e-stop cleared by {msg.source}", robot_id=self.robot_id)
        self.tick()

    # ------------------------------------------------------------------ control
    def tick(self) -> None:
        """The control tick: the link's timers, the link watch, then the packets the schedule says to send."""
        now = self.ctx.now_ns()
        self.perform(self.link.poll(now))
        if not self.connected:
            return
        if self.watch.lost(now):
            self.declare_lost(f"no SIP for {self.settings.link_timeout_s:.1f} s")
            return
        packets = self.schedule.tick(self.gate.setpoint(now), now)
        if self.enable_pending:
            packets.insert(0, arcos.com_int(arcos.ENABLE, 1))
            self.enable_pending = False
        if packets:
            self.perform(self.link.send(packets))

    def begin_stop(self) -> None:
        """The service is asked to stop: zero velocity, then the link's clean close (ENABLE 0, 0.1 s,
        CLOSE 1, 0.1 s), whose steps the control tick carries on; no reconnect."""
        if self._stopping:
            return
        self._stopping = True
        self.connected = False
        if self.link.connected:
            self.perform(self.link.send([arcos.com_int(arcos.VEL, 0), arcos.com_int(arcos.RVEL, 0)]))
        self.perform(self.link.stop(self.ctx.now_ns()))

    def stop(self) -> None:
        """The service stops now: what is left of the clean close goes out at once."""
        self.begin_stop()
        self.perform(self.link.finish(self.ctx.now_ns()))


def start(ctx: ServiceContext, settings: Settings) -> None:
    """Wire the bridge: subscriptions, the control timer, the clean close on stop; connect at once."""
    bridge = Bridge(ctx, settings)
    ctx.subscribe(ctx.keys.cmd_vel(bridge.robot_id), VelocityCommand, bridge.on_cmd_vel)
    for key in ctx.keys.estop_listen(bridge.robot_id):
        ctx.subscribe(key, EStop, bridge.on_estop)
    ctx.every(settings.control_period_s, bridge.tick)
    ctx.before_stop(bridge.begin_stop, lambda: bridge.link.stopped, max_s=1.0)
    ctx.on_stop(bridge.stop)
    ctx.log.info("bridge for robot %s (%s) on %s", bridge.robot_id, bridge.model.name, settings.port)
    bridge.perform(bridge.link.poll(ctx.now_ns()))
