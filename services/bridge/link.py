"""One robot's ARCOS link as a state machine without I/O: open, handshake, packets, clean close, reconnect.

The driver (the bridge's adapter, or a test) owns the byte stream and the time. It tells the link what
happened — bytes received (`feed`), time passing (`poll`), the stream opened or not (`opened`,
`open_failed`), the stream broke (`stream_failed`), the driver gives the link up (`drop`) or the service
stops (`stop`, `finish`) — and each call returns the actions (actions.py) to perform, in order. Time comes
only from the `now_ns` arguments, so the link runs the same on the wall clock and on a simulator's.

Lifecycle: waiting → (`Open`) opening → handshake (handshake.py) → connected → closing → waiting, with
backoff between attempts: `backoff_initial_s` after a lost link, doubling up to `backoff_max_s` while
attempts fail. Giving up a link that still works (`drop`, `stop`) closes it cleanly, as ARIA disconnects:
ENABLE 0, 0.1 s, CLOSE 1, 0.1 s, close. A broken stream is only closed.
"""

from __future__ import annotations

from services.bridge import arcos
from services.bridge.actions import Action, Close, ConnectFailed, Lost, Open, Packets, SetBaud, Write
from services.bridge.handshake import NS, Discard, Handshaker

CLOSE_STEP_S = 0.1  # ENABLE 0 -> CLOSE 1 -> closing the stream (ARIA's disconnect)


class ArcosLink:
    """The link to one robot. Every method runs on the driver's one thread; none blocks or reads a clock."""

    def __init__(
        self,
        url: str,
        *,
        serial: bool,
        baud: int = 9600,
        switch_baud: int | None = 38400,
        config_timeout_s: float = 1.0,
        backoff_initial_s: float = 0.5,
        backoff_max_s: float = 5.0,
    ) -> None:
        self.url = url
        self.serial = serial
        self.baud = baud
        self.switch_baud = switch_baud
        self.config_timeout_s = config_timeout_s
        self.backoff_initial_ns = round(backoff_initial_s * NS)
        self.backoff_max_ns = round(backoff_max_s * NS)
        self.state = "waiting"  # waiting, opening, handshake, connected, closing, stopped
        self.parser = arcos.PacketParser()
        self.handshaker: Handshaker | None = None
        self._delay_ns = self.backoff_initial_ns
        self._retry_ns: int | None = None  # None: open at the first poll
        self._discard_before_ns: int | None = None
        self._closing: list[tuple[int, Action]] = []  # (due ns, action) of the clean close
        self._stop_when_closed = False

    @property
    def connected(self) -> bool:
        """True from the handshake's end until the link is lost, dropped or stopped."""
        return self.state == "connected"

    @property
    def stopped(self) -> bool:
        """True once `stop` has finished (the stream is closed and stays closed)."""
        return self.state == "stopped"

    # ------------------------------------------------------------------ driver inputs
    def poll(self, now_ns: int) -> list[Action]:
        """Time passes: open when the backoff is over, timeouts of the handshake, expired partial packets,
        the steps of a clean close."""
        state = self.state
        if state == "waiting":
            if self._retry_ns is None or now_ns >= self._retry_ns:
                self.state = "opening"
                return [Open(self.url, self.baud)]
            return []
        if state == "handshake":
            assert self.handshaker is not None
            out = self._packets(self.parser.feed(b"", now_ns), now_ns)
            if self.state == "handshake":
                out += self._from_handshake(self.handshaker.poll(now_ns), now_ns)
            return out
        if state == "connected":
            return self._connected_packets(self.parser.feed(b"", now_ns), now_ns)
        if state == "closing":
            return self._close_steps(now_ns)
        return []

    def feed(self, data: bytes, now_ns: int) -> list[Action]:
        """Bytes from the stream, received at `now_ns`."""
        if self.state not in ("handshake", "connected"):
            return []  # before the handshake starts, or from a link being closed: not for anyone
        if self._discard_before_ns is not None and now_ns < self._discard_before_ns:
            return []
        return self._packets(self.parser.feed(data, now_ns), now_ns)

    def opened(self, now_ns: int) -> list[Action]:
        """The stream asked for by `Open` is open: start the handshake."""
        if self.state != "opening":
            return []
        self.state = "handshake"
        self.parser = arcos.PacketParser()
        self._discard_before_ns = None
        self.handshaker = Handshaker(
            self.url,
            serial=self.serial,
            baud=self.baud,
            switch_baud=self.switch_baud,
            config_timeout_s=self.config_timeout_s,
        )
        return self._from_handshake(self.handshaker.start(now_ns), now_ns)

    def open_failed(self, reason: str, now_ns: int) -> list[Action]:
        """The stream asked for by `Open` did not open."""
        if self.state != "opening":
            return []
        return [ConnectFailed(reason), *self._after_attempt(now_ns, failed=True)]

    def stream_failed(self, reason: str, now_ns: int) -> list[Action]:
        """The stream broke (EOF, a read or write error): close it, no clean close; reconnect after backoff."""
        state = self.state
        if state == "handshake":
            failure = ConnectFailed(f"{self.url}: link failed during handshake: {reason}")
            return [Close(), failure, *self._after_attempt(now_ns, failed=True)]
        if state == "connected":
            return [Close(), Lost(reason), *self._after_attempt(now_ns, failed=False)]
        if state == "closing":  # already given up: skip the rest of the clean close
            self._closing.clear()
            return [Close(), *self._after_attempt(now_ns, failed=False)]
        return []

    def drop(self, reason: str, now_ns: int) -> list[Action]:
        """The driver gives up a connected link that may still carry bytes (no SIP for a while, a robot
        reset): `Lost`, the clean close, then a reconnect after backoff."""
        if self.state != "connected":
            return []
        return [Lost(reason), *self._begin_close(now_ns)]

    def send(self, packets: list[bytes]) -> list[Action]:
        """Commands for a connected robot (nothing while not connected)."""
        if self.state != "connected":
            return []
        return [Write(p) for p in packets]

    def stop(self, now_ns: int) -> list[Action]:
        """The service stops: close cleanly if the robot is open (the steps follow on `poll`), and do not
        reconnect. `stopped` is true when done."""
        self._stop_when_closed = True
        state = self.state
        if state == "connected" or (state == "handshake" and self.handshaker and self.handshaker.robot_open):
            return self._begin_close(now_ns)
        if state == "handshake":
            self.state = "stopped"
            return [Close()]
        if state in ("waiting", "opening"):
            self.state = "stopped"
        return []

    def finish(self, now_ns: int) -> list[Action]:
        """Stop now, with no time left to wait: what remains of the clean close goes out at once."""
        out = self.stop(now_ns) if not self._stop_when_closed else []
        if self.state == "closing":
            out += [action for _, action in self._closing]
            self._closing.clear()
            self.state = "stopped"
        return out

    # ------------------------------------------------------------------ internals
    def _packets(self, packets: list[arcos.Packet], now_ns: int) -> list[Action]:
        if self.state == "connected":
            return self._connected_packets(packets, now_ns)
        out: list[Action] = []
        for i, packet in enumerate(packets):
            if self.state != "handshake":
                break
            assert self.handshaker is not None
            out += self._from_handshake(self.handshaker.packet(packet, now_ns), now_ns)
            if self.state == "connected":  # what followed the handshake's last reply is the robot's data
                out += self._connected_packets(packets[i + 1 :], now_ns)
                break
        return out

    def _connected_packets(self, packets: list[arcos.Packet], now_ns: int) -> list[Action]:
        drops = self.parser.take_drops()
        return [Packets(packets, now_ns, drops)] if packets or drops else []

    def _from_handshake(self, actions: list[Action | Discard], now_ns: int) -> list[Action]:
        out: list[Action] = []
        for action in actions:
            if isinstance(action, Discard | SetBaud):
                # Input received before this moment came before the robot's answer (or at the old rate).
                self.parser.reset()
                self.parser.take_drops()
                self._discard_before_ns = now_ns
                if isinstance(action, Discard):
                    continue
            out.append(action)
        assert self.handshaker is not None
        if self.handshaker.phase == "done":
            self.state = "connected"
            self._delay_ns = self.backoff_initial_ns
        elif self.handshaker.phase == "failed":
            out += [Close(), *self._after_attempt(now_ns, failed=True)]
        return out

    def _begin_close(self, now_ns: int) -> list[Action]:
        self.state = "closing"
        step = round(CLOSE_STEP_S * NS)
        self._closing = [
            (now_ns + step, Write(arcos.com_int(arcos.CLOSE, 1))),
            (now_ns + 2 * step, Close()),
        ]
        return [Write(arcos.com_int(arcos.ENABLE, 0))]

    def _close_steps(self, now_ns: int) -> list[Action]:
        out: list[Action] = []
        while self._closing and self._closing[0][0] <= now_ns:
            out.append(self._closing.pop(0)[1])
        if not self._closing:
            out += self._after_attempt(now_ns, failed=False)
        return out

    def _after_attempt(self, now_ns: int, *, failed: bool) -> list[Action]:
        """Wait the backoff before the next attempt (it doubles while attempts fail), or stay stopped."""
        self.handshaker = None
        if self._stop_when_closed:
            self.state = "stopped"
            return []
        self.state = "waiting"
        self._retry_ns = now_ns + self._delay_ns
        if failed:
            self._delay_ns = min(self._delay_ns * 2, self.backoff_max_ns)
        return []
