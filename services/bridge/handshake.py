"""The ARCOS connect handshake of one attempt, as a state machine without I/O (ARIA's asyncConnectHandler).

SYNC0, SYNC1, SYNC2, each answered with its own number (1 s per reply, at most 10 missed replies and 10 s in
all); a SIP instead means the robot is still open from an earlier client: CLOSE 1, 0.2 s, drop what came
meanwhile, start over. SYNC2's reply names the robot. Then 0.1 s, OPEN 1, CONFIG 1 every 200 ms until a
CONFIG packet or `config_timeout_s`; on a serial device whose CONFIG says autobaud 2, HOSTBAUD, the port's
own rate, PULSE and 1 s for any packet at the new rate (without one, back to the old rate). Last ENABLE 1
and SONAR 1. Facts: ../shared/reference/arcos-protocol.md §4 (handshake), §6 (timing), §7 (CONFIG).

`start`, `packet` and `poll` take the time in ns and return actions (actions.py) plus `Discard`, which the
link handles itself. Time comes only from those arguments.
"""

from __future__ import annotations

from dataclasses import dataclass

from services.bridge import arcos
from services.bridge.actions import Action, Connected, ConnectFailed, Handshake, Note, SetBaud, Write
from services.bridge.sip import RobotConfig, SipError, parse_config, parse_sync2

SYNC_TIMEOUT_S = 1.0  # ARIA waits 1000 ms for each SYNC reply
MAX_MISSES = 10  # ARIA gives up after more than 10 missed replies
HANDSHAKE_TIMEOUT_S = 10.0  # MobileSim's limit for the whole handshake
REOPEN_WAIT_S = 0.2  # after CLOSE to a robot found open, before syncing again
OPEN_DELAY_S = 0.1  # ARIA sleeps one 100 ms cycle between SYNC2's reply and OPEN
CONFIG_RETRY_S = 0.2  # ARIA repeats CONFIG 1 at most every 200 ms
BAUD_SETTLE_S = 0.05  # between HOSTBAUD and changing the port's own rate
BAUD_CHECK_S = 1.0  # how long a packet at the new rate may take

NS = 1_000_000_000


@dataclass(frozen=True, slots=True)
class Discard:
    """For the link: drop the input received until now (a partial packet, and bytes stamped earlier)."""


class Handshaker:
    """One connection attempt's handshake. Feed it every packet received (`packet`) and the time (`poll`);
    it ends with `Connected(handshake)` or `ConnectFailed(reason)` among its actions (`phase` "done" or
    "failed")."""

    def __init__(
        self,
        url: str,
        *,
        serial: bool,
        baud: int,
        switch_baud: int | None,
        config_timeout_s: float,
        sync_timeout_s: float = SYNC_TIMEOUT_S,
        handshake_timeout_s: float = HANDSHAKE_TIMEOUT_S,
        max_misses: int = MAX_MISSES,
    ) -> None:
        self.url = url
        self.serial = serial
        self.baud = baud
        self.switch_baud = switch_baud
        self.config_timeout_ns = round(config_timeout_s * NS)
        self.sync_timeout_ns = round(sync_timeout_s * NS)
        self.handshake_timeout_ns = round(handshake_timeout_s * NS)
        self.max_misses = max_misses
        self.phase = "idle"
        self.robot_open = False  # OPEN has been sent: closing now takes ENABLE 0 and CLOSE
        self._sync = 0  # the SYNC number awaited
        self._misses = 0
        self._deadline_ns = 0  # the whole handshake
        self._wait_ns = 0  # the current phase's timeout
        self._config_deadline_ns = 0
        self._ident: tuple[str, str, str] | None = None
        self._config: RobotConfig | None = None
        self._target_baud = baud

    # ------------------------------------------------------------------ inputs
    def start(self, now_ns: int) -> list[Action | Discard]:
        """The stream is open: begin with SYNC0."""
        self._deadline_ns = now_ns + self.handshake_timeout_ns
        self._sync, self._misses = 0, 0
        return self._send_sync(now_ns)

    def packet(self, packet: arcos.Packet, now_ns: int) -> list[Action | Discard]:
        """One packet from the robot, received at `now_ns`."""
        if self.phase == "sync":
            return self._sync_reply(packet, now_ns)
        if self.phase == "config" and packet.ptype == arcos.CONFIG_TYPE:
            try:
                self._config = parse_config(packet.data)
            except SipError as exc:
                return [
                    Note("warning", f"{self.url}: dropped CONFIG packet: {exc}"),
                    *self._ask_config(now_ns),
                ]
            return self._after_config(now_ns)
        if self.phase == "baud_check":  # any packet at the new rate will do
            return [
                Note("info", f"{self.url}: switched to {self._target_baud} baud"),
                *self._finish(self._target_baud),
            ]
        return []  # while waiting, and SIPs before the handshake is done: not the robot's answer

    def poll(self, now_ns: int) -> list[Action | Discard]:
        """Time passes: a reply that did not come, a wait that is over."""
        phase = self.phase
        if phase == "sync" and now_ns >= self._wait_ns:
            self._misses += 1
            self._sync = 0
            return self._send_sync(now_ns)
        if phase == "reopen" and now_ns >= self._wait_ns:
            self._sync = 0
            return [Discard(), *self._send_sync(now_ns)]
        if phase == "pre_open" and now_ns >= self._wait_ns:
            self.robot_open = True
            return [Write(arcos.com_int(arcos.OPEN, 1)), *self._start_config(now_ns)]
        if phase == "config":
            if now_ns >= self._config_deadline_ns:
                seconds = self.config_timeout_ns / NS
                text = (
                    f"{self.url}: no CONFIG packet within {seconds:.1f} s; going on with the parameter file"
                )
                return [Note("info", text), *self._after_config(now_ns)]
            if now_ns >= self._wait_ns:
                return self._ask_config(now_ns)
        if phase == "baud_settle" and now_ns >= self._wait_ns:
            self.phase, self._wait_ns = "baud_check", now_ns + round(BAUD_CHECK_S * NS)
            return [SetBaud(self._target_baud), Write(arcos.com(arcos.PULSE))]
        if phase == "baud_check" and now_ns >= self._wait_ns:
            text = f"{self.url}: no packet at {self._target_baud} baud; back to {self.baud}"
            return [Note("warning", text), SetBaud(self.baud), *self._finish(self.baud)]
        return []

    # ------------------------------------------------------------------ steps
    def _send_sync(self, now_ns: int) -> list[Action | Discard]:
        if now_ns >= self._deadline_ns or self._misses > self.max_misses:
            elapsed_s = (now_ns - self._deadline_ns + self.handshake_timeout_ns) / NS
            return self._fail(
                f"{self.url}: no handshake after {self._misses} missed replies ({elapsed_s:.1f} s)"
            )
        self.phase, self._wait_ns = "sync", now_ns + self.sync_timeout_ns
        return [Write(arcos.com(self._sync))]

    def _sync_reply(self, packet: arcos.Packet, now_ns: int) -> list[Action | Discard]:
        if packet.ptype in arcos.SIP_TYPES:
            # Already open (a previous client vanished): close it and start over, as ARIA does.
            self.phase, self._wait_ns = "reopen", now_ns + round(REOPEN_WAIT_S * NS)
            text = f"{self.url}: the robot is still open; closing it and starting over"
            return [Note("info", text), Write(arcos.com_int(arcos.CLOSE, 1))]
        if packet.ptype != self._sync:
            self._sync = 0
            return self._send_sync(now_ns)
        if self._sync < 2:
            self._sync += 1
            return self._send_sync(now_ns)
        try:
            self._ident = parse_sync2(packet.data)
        except SipError as exc:
            return self._fail(f"{self.url}: bad SYNC2 reply: {exc}")
        self.phase, self._wait_ns = "pre_open", now_ns + round(OPEN_DELAY_S * NS)
        return []

    def _start_config(self, now_ns: int) -> list[Action | Discard]:
        if self.config_timeout_ns <= 0:
            return self._after_config(now_ns)
        self.phase, self._config_deadline_ns = "config", now_ns + self.config_timeout_ns
        return self._ask_config(now_ns)

    def _ask_config(self, now_ns: int) -> list[Action | Discard]:
        self._wait_ns = min(now_ns + round(CONFIG_RETRY_S * NS), self._config_deadline_ns)
        return [Write(arcos.com_int(arcos.CONFIG, 1))]

    def _after_config(self, now_ns: int) -> list[Action | Discard]:
        """HOSTBAUD on a serial device when CONFIG says autobaud == 2 (and a faster rate is asked for)."""
        if not self.serial:
            return self._finish(None)
        target, config = self.switch_baud, self._config
        if config is None or config.autobaud != 2 or target is None or target == self.baud:
            return self._finish(self.baud)
        code = arcos.HOSTBAUD_CODES.get(target)
        if code is None:
            text = f"{self.url}: no HOSTBAUD code for {target} baud; staying at {self.baud}"
            return [Note("warning", text), *self._finish(self.baud)]
        self._target_baud = target
        self.phase, self._wait_ns = "baud_settle", now_ns + round(BAUD_SETTLE_S * NS)
        return [Write(arcos.com_int(arcos.HOSTBAUD, code))]

    def _finish(self, baud: int | None) -> list[Action | Discard]:
        assert self._ident is not None
        self.phase = "done"
        name, cls, sub = self._ident
        return [
            Write(arcos.com_int(arcos.ENABLE, 1)),
            Write(arcos.com_int(arcos.SONAR, 1)),
            Connected(Handshake(name, cls, sub, self._config, baud)),
        ]

    def _fail(self, reason: str) -> list[Action | Discard]:
        self.phase = "failed"
        return [ConnectFailed(reason)]
