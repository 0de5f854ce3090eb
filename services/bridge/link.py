"""The connection to one robot over pyserial: handshake, reading packets, sending commands, reconnecting.

`serial.serial_for_url(url)` means the same code drives a serial device (`/dev/ttyUSB0`, 9600 baud, then
HOSTBAUD to a faster rate when CONFIG allows, as ARIA does) and a TCP simulator (`socket://127.0.0.1:8101`).
Facts: shared/reference/arcos-protocol.md §4 (handshake), §6 (timing), §7 (CONFIG).
"""

from __future__ import annotations

import contextlib
import logging
import select
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

import serial

from services.bridge import arcos
from services.bridge.sip import RobotConfig, SipError, parse_config, parse_sync2

log = logging.getLogger("intercept.bridge.link")


class LinkError(Exception):
    """The robot could not be reached or did not complete the handshake."""


@dataclass(frozen=True)
class Handshake:
    """What the robot said about itself while connecting."""

    name: str
    robot_class: str
    subclass: str
    config: RobotConfig | None
    baud: int | None


def is_serial_device(url: str) -> bool:
    """True for a local serial device path (baud rates apply), False for a URL such as `socket://...`."""
    return "://" not in url


class ArcosLink:
    """One open connection to a robot. Not thread-safe except `send` (which holds a lock)."""

    def __init__(
        self,
        url: str,
        *,
        baud: int = 9600,
        switch_baud: int | None = 38400,
        sync_timeout_s: float = 1.0,
        config_timeout_s: float = 1.0,
        handshake_timeout_s: float = 10.0,
        clock_ns: Callable[[], int] = time.time_ns,
    ) -> None:
        self.url = url
        self.baud = baud
        self.switch_baud = switch_baud
        self.sync_timeout_s = sync_timeout_s
        self.config_timeout_s = config_timeout_s
        self.handshake_timeout_s = handshake_timeout_s
        self.clock_ns = clock_ns
        self.parser = arcos.PacketParser()
        self.port: serial.SerialBase | None = None
        self._send_lock = threading.Lock()
        self._backlog: list[arcos.Packet] = []

    # ------------------------------------------------------------------ low level
    def send(self, packet: bytes) -> None:
        """Write one packet; raises `serial.SerialException` / `OSError` if the link is broken."""
        port = self.port
        if port is None:
            raise serial.SerialException("link is not open")
        with self._send_lock:
            port.write(packet)

    def read_packets(self, timeout_s: float) -> tuple[list[arcos.Packet], int]:
        """Wait up to `timeout_s` for bytes; return the complete packets and their receipt time (ns)."""
        if self._backlog:
            out, self._backlog = self._backlog, []
            return out, self.clock_ns()
        port = self.port
        if port is None:
            raise serial.SerialException("link is not open")
        ready, _, _ = select.select([port.fileno()], [], [], timeout_s)
        now = self.clock_ns()
        data = port.read(4096) if ready else b""
        if ready and not data and not is_serial_device(self.url):
            raise serial.SerialException("connection closed by the robot")
        return self.parser.feed(data, now), now

    def _wait_packet(self, timeout_s: float, want: Callable[[arcos.Packet], bool]) -> arcos.Packet | None:
        deadline = time.monotonic() + timeout_s
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                return None
            packets, _ = self.read_packets(min(left, 0.05))
            for i, p in enumerate(packets):
                if want(p):
                    self._backlog = packets[i + 1 :] + self._backlog
                    return p

    # ------------------------------------------------------------------ connect / disconnect
    def open(self) -> Handshake:
        """Open the port and run the handshake: SYNC0/1/2, OPEN, CONFIG, [HOSTBAUD], ENABLE 1, SONAR 1."""
        try:
            self.port = serial.serial_for_url(self.url, baudrate=self.baud, timeout=0, write_timeout=2.0)
        except (serial.SerialException, OSError, ValueError) as exc:
            raise LinkError(f"cannot open {self.url}: {exc}") from exc
        try:
            return self._handshake()
        except (serial.SerialException, OSError) as exc:
            self.close(clean=False)
            raise LinkError(f"{self.url}: link failed during handshake: {exc}") from exc
        except LinkError:
            self.close(clean=False)
            raise

    def _handshake(self) -> Handshake:
        assert self.port is not None
        self.port.reset_input_buffer()
        self.parser.reset()
        deadline = time.monotonic() + self.handshake_timeout_s
        state, misses = 0, 0
        ident: tuple[str, str, str] | None = None
        while state < 3:
            if time.monotonic() > deadline or misses > 10:
                raise LinkError(f"{self.url}: no handshake after {misses} missed replies")
            self.send(arcos.com(state))
            reply = self._wait_packet(self.sync_timeout_s, lambda p: True)
            if reply is None:
                misses += 1
                state = 0
            elif reply.ptype in arcos.SIP_TYPES:
                # Already open (a previous client vanished): close it and start over, as ARIA does.
                self.send(arcos.com_int(arcos.CLOSE, 1))
                time.sleep(0.2)
                self.port.reset_input_buffer()
                self.parser.reset()
                self._backlog.clear()
                state = 0
            elif reply.ptype == state:
                if state == 2:
                    try:
                        ident = parse_sync2(reply.data)
                    except SipError as exc:
                        raise LinkError(f"{self.url}: bad SYNC2 reply: {exc}") from exc
                state += 1
            else:
                state = 0
        assert ident is not None
        time.sleep(0.1)  # ARIA sleeps one cycle before OPEN
        self.send(arcos.com_int(arcos.OPEN, 1))
        config = self._request_config()
        baud = self._switch_baud(config)
        self.send(arcos.com_int(arcos.ENABLE, 1))
        self.send(arcos.com_int(arcos.SONAR, 1))
        name, cls, sub = ident
        return Handshake(name, cls, sub, config, baud)

    def _request_config(self) -> RobotConfig | None:
        """CONFIG 1, repeated every 200 ms, for at most `config_timeout_s`; None if the robot sends none."""
        deadline = time.monotonic() + self.config_timeout_s
        while time.monotonic() < deadline:
            self.send(arcos.com_int(arcos.CONFIG, 1))
            reply = self._wait_packet(
                min(0.2, deadline - time.monotonic()), lambda p: p.ptype == arcos.CONFIG_TYPE
            )
            if reply is not None:
                try:
                    return parse_config(reply.data)
                except SipError as exc:
                    log.warning("%s: dropped CONFIG packet: %s", self.url, exc)
        log.info(
            "%s: no CONFIG packet within %.1f s; going on with the parameter file",
            self.url,
            self.config_timeout_s,
        )
        return None

    def _switch_baud(self, config: RobotConfig | None) -> int | None:
        """HOSTBAUD to `switch_baud` on a serial device when CONFIG says autobaud == 2; back off if it fails."""
        assert self.port is not None
        if not is_serial_device(self.url):
            return None
        target = self.switch_baud
        if config is None or config.autobaud != 2 or target is None or target == self.baud:
            return self.baud
        code = arcos.HOSTBAUD_CODES.get(target)
        if code is None:
            log.warning("%s: no HOSTBAUD code for %d baud; staying at %d", self.url, target, self.baud)
            return self.baud
        self.send(arcos.com_int(arcos.HOSTBAUD, code))
        self.port.flush()
        time.sleep(0.05)
        self.port.baudrate = target
        self.parser.reset()
        self.send(arcos.com(arcos.PULSE))
        if self._wait_packet(1.0, lambda p: True) is not None:
            log.info("%s: switched to %d baud", self.url, target)
            return target
        log.warning("%s: no packet at %d baud; back to %d", self.url, target, self.baud)
        self.port.baudrate = self.baud
        self.parser.reset()
        return self.baud

    def close(self, clean: bool = True) -> None:
        """Close the port; with `clean`, first ENABLE 0, 100 ms, CLOSE (ARIA's disconnect)."""
        port, self.port = self.port, None
        if port is None:
            return
        if clean:
            try:
                with self._send_lock:
                    port.write(arcos.com_int(arcos.ENABLE, 0))
                    port.flush()
                time.sleep(0.1)
                with self._send_lock:
                    port.write(arcos.com_int(arcos.CLOSE, 1))
                    port.flush()
                time.sleep(0.1)
            except (serial.SerialException, OSError) as exc:
                log.info("%s: clean close failed: %s", self.url, exc)
        with contextlib.suppress(serial.SerialException, OSError):
            port.close()


class LinkSupervisor:
    """Keeps one robot connected on its own thread: connect, read, hand packets on, reconnect with backoff.

    Callbacks run on the supervisor thread (the adapter hands them to its worker with `call_soon`):
    `on_connected(handshake)`, `on_packets(packets, received_ns, drop_reasons)`, `on_lost(reason)`,
    `on_connect_failed(reason)`. `drop(reason)` (any thread) forces a reconnect, e.g. when no SIP came for 2 s.
    """

    def __init__(
        self,
        make_link: Callable[[], ArcosLink],
        *,
        on_connected: Callable[[Handshake], None],
        on_packets: Callable[[list[arcos.Packet], int, list[str]], None],
        on_lost: Callable[[str], None],
        on_connect_failed: Callable[[str], None],
        backoff_s: tuple[float, float] = (0.5, 5.0),
        read_timeout_s: float = 0.02,
    ) -> None:
        self._make_link = make_link
        self._on_connected = on_connected
        self._on_packets = on_packets
        self._on_lost = on_lost
        self._on_connect_failed = on_connect_failed
        self._backoff_s = backoff_s
        self._read_timeout_s = read_timeout_s
        self._stop = threading.Event()
        self._drop_reason: str | None = None
        self._link: ArcosLink | None = None
        self._link_lock = threading.Lock()
        self._thread = threading.Thread(target=self._run, name="bridge-link", daemon=True)

    @property
    def connected(self) -> bool:
        """True while a handshaken link is up."""
        return self._link is not None

    def start(self) -> None:
        """Start the supervisor thread."""
        self._thread.start()

    def stop(self, timeout_s: float = 3.0) -> None:
        """Disconnect cleanly (ENABLE 0, CLOSE) and end the thread."""
        self._stop.set()
        self._thread.join(timeout_s)

    def drop(self, reason: str) -> None:
        """Close the current link and reconnect."""
        self._drop_reason = reason

    def send(self, packets: list[bytes]) -> bool:
        """Send packets on the current link; False if there is none or the write failed (a reconnect follows)."""
        with self._link_lock:
            link = self._link
        if link is None:
            return False
        try:
            for p in packets:
                link.send(p)
        except (serial.SerialException, OSError) as exc:
            self.drop(f"write failed: {exc}")
            return False
        return True

    def _run(self) -> None:
        delay = self._backoff_s[0]
        while not self._stop.is_set():
            link = self._make_link()
            try:
                handshake = link.open()
            except LinkError as exc:
                self._on_connect_failed(str(exc))
                self._stop.wait(delay)
                delay = min(delay * 2, self._backoff_s[1])
                continue
            delay = self._backoff_s[0]
            self._drop_reason = None
            with self._link_lock:
                self._link = link
            self._on_connected(handshake)
            reason = self._read_until_lost(link)
            with self._link_lock:
                self._link = None
            # A broken port cannot carry ENABLE 0 / CLOSE; a silent one (no SIPs) may still take them.
            link.close(clean=not reason.startswith(("read failed", "write failed")))
            if not self._stop.is_set():
                self._on_lost(reason)
                self._stop.wait(delay)

    def _read_until_lost(self, link: ArcosLink) -> str:
        while not self._stop.is_set():
            if self._drop_reason is not None:
                return self._drop_reason
            try:
                packets, received_ns = link.read_packets(self._read_timeout_s)
            except (serial.SerialException, OSError) as exc:
                return f"read failed: {exc}"
            drops = link.parser.take_drops()
            if packets or drops:
                self._on_packets(packets, received_ns, drops)
        return "stopping"
