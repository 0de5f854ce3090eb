"""The robot side of ARCOS, MobileSim-style: a session per client on any byte stream, TCP and pty servers.

`ArcosSession` is the protocol: it takes received bytes and returns the bytes to send (handshake replies,
CONFIG), and `poll()` returns the SIPs due (one per 100 ms snapshot of the simulated robot, after OPEN).
`StreamLink` serves a session over a socket or a file descriptor; `ArcosTcpServer` listens on
127.0.0.1:<port> (one client at a time: a second one is accepted and closed at once, a vanished client frees
the port); `ArcosPtyServer` serves the robot on a pseudo-terminal so serial clients (pyserial) can connect.

Command semantics follow ../shared/reference/arcos-protocol.md §3-§7. Malformed or unknown traffic is
ignored and counted in `counters` (see `sim.arcos_packets.PacketParser`, plus `unknown_command`,
`bad_argument`, `not_open`, `unsupported_command`, `tx_overflow`); the first of each kind is logged.
"""

from __future__ import annotations

import contextlib
import errno
import logging
import math
import os
import select
import socket
import struct
import threading
import time
import tty
from collections import Counter
from collections.abc import Callable

from sim.arcos_packets import (
    PacketParser,
    encode_config,
    encode_sip,
    int_arg,
    sync_reply,
)
from sim.simulation import Simulation

log = logging.getLogger("sim.arcos")

# Command numbers (ArCommands.h).
PULSE, OPEN, CLOSE = 0, 1, 2
ENABLE, SETA, SETV, SETO, MOVE, ROTATE, SETRV, VEL, HEAD, DHEAD = 4, 5, 6, 7, 8, 9, 10, 11, 12, 13
CONFIG, RVEL, DCHEAD, SETRA, SONAR, STOP, VEL2, ESTOP = 18, 21, 22, 23, 28, 29, 32, 55
SIM_SET_POSE, SIM_RESET = 224, 225
# Known commands this robot accepts and ignores (no such hardware, or serial-only settings).
_IGNORED = frozenset(
    {
        3,
        15,
        17,
        19,
        20,
        26,
        30,
        33,
        35,
        36,
        37,
        40,
        41,
        42,
        43,
        44,
        45,
        47,
        49,
        50,
        51,
        52,
        56,
        58,
        60,
        61,
        62,
    }
    | {65, 66, 67, 90, 91, 92, 95, 96, 97, 98, 110, 113, 125, 126, 127, 128, 129, 250, 253}
    | set(range(70, 88))
    | {230, 231, 232, 233, 236, 237, 238, 239}
)
MAX_TX_BUFFER = 16384


class ArcosSession:
    """One client's ARCOS session with a simulated robot."""

    def __init__(
        self,
        sim: Simulation,
        robot_id: str,
        counters: Counter[str] | None = None,
        sip_tail: bool = True,
        source: str = "arcos",
    ) -> None:
        self.sim = sim
        self.robot = sim.robot(robot_id)
        self.model = self.robot.model
        self.counters: Counter[str] = counters if counters is not None else Counter()
        self.parser = PacketParser(self.counters)
        self.sip_tail = sip_tail
        self.source = source
        self.sync_state = 0  # next SYNC expected; 3 = handshake done
        self.is_open = False
        self._sip_cursor = 0
        self._logged: set[str] = set()

    # ---------------------------------------------------------------------------------------- input
    def receive(self, data: bytes, now_s: float) -> bytes:
        """Handle received bytes (wall/monotonic time `now_s` for the packet-gap timeout); returns replies."""
        packets = self.parser.feed(data, now_s)
        self._log_new_counters()
        out = bytearray()
        if packets:
            with self.sim.lock:
                for ptype, pdata in packets:
                    out += self._handle_safely(ptype, pdata)
        self._log_new_counters()
        return bytes(out)

    def expire(self, now_s: float) -> bytes:
        """Let a stale partial packet time out (call when idle)."""
        packets = self.parser.expire(now_s)
        out = bytearray()
        if packets:
            with self.sim.lock:
                for ptype, pdata in packets:
                    out += self._handle_safely(ptype, pdata)
        self._log_new_counters()
        return bytes(out)

    def _handle_safely(self, ptype: int, data: bytes) -> bytes:
        try:
            return self._handle(ptype, data)
        except Exception:  # a packet that trips a bug is dropped, the session goes on
            self.counters["handler_error"] += 1
            if "handler_error" not in self._logged:
                self._logged.add("handler_error")
                log.exception("%s robot %s: command %d failed", self.source, self.robot.id, ptype)
            return b""

    def _drop(self, reason: str, detail: str = "") -> None:
        self.counters[reason] += 1
        self._log_new_counters(detail)

    def _log_new_counters(self, detail: str = "") -> None:
        for reason, n in self.counters.items():
            if n and reason not in self._logged:
                self._logged.add(reason)
                log.warning("%s robot %s: ignored input (%s) %s", self.source, self.robot.id, reason, detail)

    def _handle(self, ptype: int, data: bytes) -> bytes:
        t = self.sim.t_s
        if not self.is_open:
            return self._handle_closed(ptype, data)
        robot = self.robot
        robot.note_command(t)
        if ptype in (PULSE, OPEN):
            return b""
        if ptype == CLOSE:
            self._end()
            return b""
        if ptype == CONFIG:
            return self._config()
        if ptype == STOP:
            robot.stop()
            return b""
        if ptype == ESTOP:
            robot.emergency_stop()
            return b""
        if ptype == SETO:
            robot.reset_odometry()
            return b""
        if ptype == SIM_SET_POSE:
            return self._sim_set_pose(data)
        if ptype == SIM_RESET:
            robot.set_true_pose(*robot.spec.start)
            return b""
        if ptype in _IGNORED:
            self.counters["unsupported_command"] += 1
            return b""
        handler = self._INT_COMMANDS.get(ptype)
        if handler is None:
            self._drop("unknown_command", f"type {ptype}")
            return b""
        ignore_sign = ptype in (ENABLE, SONAR, SETV, SETRV)
        value = int_arg(data, honour_sign=not ignore_sign)
        if value is None:
            self._drop("bad_argument", f"type {ptype} with {len(data)} data bytes")
            return b""
        handler(self, value)
        return b""

    def _handle_closed(self, ptype: int, data: bytes) -> bytes:
        if ptype == OPEN and (data or self.sync_state == 3):  # after the handshake, or ARIA's "dislodge" OPEN
            self._open()
            return b""
        if ptype == CLOSE and data:  # CLOSE (with its argument) while not open: nothing to close
            self.sync_state = 0
            return b""
        if ptype in (0, 1, 2):  # SYNC0/1/2; out of sequence, adopt the client's number (as MobileSim)
            self.sync_state = ptype + 1
            return sync_reply(ptype, self.model)
        self._drop("not_open", f"type {ptype} before OPEN")
        return b""

    def _open(self) -> None:
        robot = self.robot
        if not self.is_open:
            robot.open_links += 1
        self.is_open = True
        self.sync_state = 3
        robot.note_command(self.sim.t_s)
        robot.motors_enabled = True
        robot.sonar_enabled = True
        robot.sonar_ring.reset_schedule(self.sim.t_s)
        self._sip_cursor = robot.last_seq
        log.info("%s robot %s: session open", self.source, robot.id)

    def _end(self) -> None:
        if self.is_open:
            log.info("%s robot %s: session closed", self.source, self.robot.id)
            self.robot.open_links = max(0, self.robot.open_links - 1)
            self.robot.stop()
        self.is_open = False
        self.sync_state = 0

    def close(self) -> None:
        """The link is gone: stop the robot, end the session."""
        with self.sim.lock:
            self._end()

    def _config(self) -> bytes:
        lim = self.robot.limits
        return encode_config(
            self.model,
            lim.max_v_mps, lim.max_omega_radps, lim.accel_mps2, lim.decel_mps2,
            lim.rot_accel_radps2, lim.rot_decel_radps2,
            self.robot.spec.watchdog_ms, self.robot.spec.sonar.cycle_ms,
            int(round(self.robot.sip_period_s * 1000)),
        )  # fmt: skip

    def _sim_set_pose(self, data: bytes) -> bytes:
        if len(data) < 13:
            self._drop("bad_argument", f"SIM_SET_POSE with {len(data)} data bytes")
            return b""
        x_mm, y_mm, th_deg = struct.unpack_from("<iii", data, 1)
        x, y = x_mm / 1000.0, y_mm / 1000.0
        if not self.sim.is_free(x, y, self.robot.id):
            self._drop("bad_argument", f"SIM_SET_POSE to occupied ({x:.2f}, {y:.2f})")
            return b""
        self.robot.set_true_pose(x, y, math.radians(th_deg))
        return b""

    # int-argument commands: value in the protocol's units (mm, mm/s, deg, deg/s, ...)
    def _enable(self, v: int) -> None:
        self.robot.motors_enabled = v != 0 and not self.robot.estop_pressed

    def _sonar(self, v: int) -> None:
        on = v != 0
        if on and not self.robot.sonar_enabled:
            self.robot.sonar_ring.reset_schedule(self.sim.t_s)
        self.robot.sonar_enabled = on

    def _seta(self, v: int) -> None:
        if v > 0:
            self.robot.limits.accel_mps2 = v / 1000.0
        elif v < 0:
            self.robot.limits.decel_mps2 = -v / 1000.0

    def _setra(self, v: int) -> None:
        if v > 0:
            self.robot.limits.rot_accel_radps2 = math.radians(v)
        elif v < 0:
            self.robot.limits.rot_decel_radps2 = math.radians(-v)

    def _setv(self, v: int) -> None:
        self.robot.limits.max_v_mps = min(abs(v) / 1000.0, self.model.max_vel_mps)

    def _setrv(self, v: int) -> None:
        self.robot.limits.max_omega_radps = min(math.radians(abs(v)), self.model.max_rot_vel_radps)

    def _vel(self, v: int) -> None:
        self.robot.command_trans(v / 1000.0)

    def _rvel(self, v: int) -> None:
        self.robot.command_rot(math.radians(v))

    def _vel2(self, v: int) -> None:
        pattern = v & 0xFFFF  # com2Bytes: high byte left, low byte right, each a signed char
        left, right = (pattern >> 8) & 0xFF, pattern & 0xFF
        left, right = left - 256 if left > 127 else left, right - 256 if right > 127 else right
        div = self.model.vel2_divisor_mm_s / 1000.0
        self.robot.command_wheels(left * div, right * div)

    def _move(self, v: int) -> None:
        self.robot.command_move(v / 1000.0)

    def _head(self, v: int) -> None:
        self.robot.command_heading(math.radians(v))

    def _dhead(self, v: int) -> None:
        self.robot.command_heading(self.robot.odom_theta_rad + math.radians(v))

    def _dchead(self, v: int) -> None:
        setpoint = self.robot.heading_setpoint_rad
        base = self.robot.odom_theta_rad if setpoint is None else setpoint
        self.robot.command_heading(base + math.radians(v))

    _INT_COMMANDS: dict[int, Callable[[ArcosSession, int], None]] = {
        ENABLE: _enable,
        SONAR: _sonar,
        SETA: _seta,
        SETRA: _setra,
        SETV: _setv,
        SETRV: _setrv,
        VEL: _vel,
        RVEL: _rvel,
        ROTATE: _rvel,
        VEL2: _vel2,
        MOVE: _move,
        HEAD: _head,
        DHEAD: _dhead,
        DCHEAD: _dchead,
    }

    # ---------------------------------------------------------------------------------------- output
    def poll(self) -> bytes:
        """The SIPs due since the last poll (one per robot snapshot, only while open)."""
        with self.sim.lock:
            if not self.is_open:
                self._sip_cursor = self.robot.last_seq
                return b""
            snaps = self.robot.snapshots_after(self._sip_cursor)
            if snaps:
                self._sip_cursor = snaps[-1].seq
        out = bytearray()
        for s in snaps:
            out += encode_sip(
                self.model,
                s.odom_x_m, s.odom_y_m, s.odom_theta_rad, s.left_mps, s.right_mps, s.omega_radps,
                s.left_stall, s.right_stall, s.motors_enabled, s.sonar_enabled, s.estop_pressed,
                s.battery_v, ((r.index, r.range_m) for r in s.sonar) if s.sonar_enabled else (),
                tail=self.sip_tail,
            )  # fmt: skip
        return bytes(out)


class LockstepLink:
    """A client's byte stream to a robot, on the sim clock: for lockstep evaluation of an ARCOS client core.

    `send(bytes)` delivers client bytes now (sim time); `step(dt_s)` advances the simulation; `receive()`
    returns everything the robot sent since the last call (replies and SIPs).
    """

    def __init__(self, sim: Simulation, robot_id: str) -> None:
        self.sim = sim
        self.session = ArcosSession(sim, robot_id, source="lockstep")
        self._rx = bytearray()

    def send(self, data: bytes) -> None:
        """Client -> robot bytes, arriving at the current sim time."""
        self._rx += self.session.receive(data, self.sim.t_s)

    def step(self, dt_s: float) -> None:
        """Advance the simulation by `dt_s` and collect the SIPs it produced."""
        self.sim.step(dt_s)
        self._rx += self.session.expire(self.sim.t_s)
        self._rx += self.session.poll()

    def receive(self) -> bytes:
        """Robot -> client bytes since the last call."""
        data = bytes(self._rx)
        self._rx.clear()
        return data


# -------------------------------------------------------------------------------------------- transports


class StreamLink:
    """Serves one `ArcosSession` over a byte stream until EOF, an I/O error or `stopping`."""

    def __init__(
        self,
        session: ArcosSession,
        fd: int,
        read: Callable[[], bytes],
        write: Callable[[bytes], int],
        stopping: threading.Event,
        eof_ends: bool = True,
    ) -> None:
        self.session = session
        self.fd = fd
        self._read = read
        self._write = write
        self.stopping = stopping
        self.eof_ends = eof_ends
        self._tx = bytearray()

    def _queue(self, data: bytes) -> None:
        if not data:
            return
        if len(self._tx) + len(data) > MAX_TX_BUFFER:  # the client is not reading: drop whole packets
            self.session.counters["tx_overflow"] += 1
            return
        self._tx += data

    def run(self) -> None:
        """The serving loop (blocks); ends the session on exit."""
        try:
            while not self.stopping.is_set():
                wlist = [self.fd] if self._tx else []
                readable, writable, _ = select.select([self.fd], wlist, [], 0.005)
                now = time.monotonic()
                if readable:
                    try:
                        data = self._read()
                    except BlockingIOError:
                        data = None
                    if data is not None:
                        if not data:
                            if self.eof_ends:
                                break
                            time.sleep(0.01)
                        self._queue(self.session.receive(data, now))
                self._queue(self.session.expire(now))
                self._queue(self.session.poll())
                if self._tx and (writable or not wlist):
                    try:
                        n = self._write(bytes(self._tx))
                        del self._tx[:n]
                    except BlockingIOError:
                        pass
        except OSError as exc:
            if exc.errno not in (errno.ECONNRESET, errno.EPIPE, errno.EBADF, errno.EIO, errno.ENOTCONN):
                log.warning("%s robot %s: link error %s", self.session.source, self.session.robot.id, exc)
        finally:
            self.session.close()


class ArcosTcpServer:
    """A robot's ARCOS TCP port: one client at a time; the port is free again as soon as it leaves."""

    def __init__(self, sim: Simulation, robot_id: str, host: str = "127.0.0.1", port: int = 8101) -> None:
        self.sim = sim
        self.robot_id = robot_id
        self.host = host
        self.requested_port = port
        self.counters: Counter[str] = Counter()
        self.sessions_served = 0
        self.stopping = threading.Event()
        self._listener: socket.socket | None = None
        self._thread: threading.Thread | None = None
        self._client_thread: threading.Thread | None = None
        self._client: socket.socket | None = None

    @property
    def port(self) -> int:
        """The bound port (the real one when asked for port 0)."""
        if self._listener is None:
            raise RuntimeError("server not started")
        return self._listener.getsockname()[1]

    def start(self) -> ArcosTcpServer:
        """Bind and start accepting; returns self."""
        sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            sock.bind((self.host, self.requested_port))
        except OSError as exc:
            sock.close()
            raise OSError(exc.errno, f"robot {self.robot_id}: cannot listen on {self.host}:{self.requested_port}: "
                          f"{exc.strerror}") from exc  # fmt: skip
        sock.listen(4)
        self._listener = sock
        self._thread = threading.Thread(target=self._accept_loop, name=f"arcos-{self.robot_id}", daemon=True)
        self._thread.start()
        log.debug(
            "robot %s: ARCOS on tcp/%s:%d", self.robot_id, self.host, self.port
        )  # `intercept sim` prints it
        return self

    def busy(self) -> bool:
        """Whether a client is connected now."""
        return self._client_thread is not None and self._client_thread.is_alive()

    def _accept_loop(self) -> None:
        assert self._listener is not None
        while not self.stopping.is_set():
            readable, _, _ = select.select([self._listener], [], [], 0.05)
            if not readable:
                continue
            try:
                conn, addr = self._listener.accept()
            except OSError:
                continue
            if self.busy():
                self.counters["rejected_busy"] += 1
                log.warning("robot %s: refused a second client %s (one client per port)", self.robot_id, addr)
                conn.close()
                continue
            conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            conn.setblocking(False)
            self._client = conn
            self._client_thread = threading.Thread(
                target=self._serve, args=(conn,), name=f"arcos-{self.robot_id}-client", daemon=True
            )
            self._client_thread.start()

    def _serve(self, conn: socket.socket) -> None:
        session = ArcosSession(self.sim, self.robot_id, self.counters, source=f"tcp/{self.port}")
        self.sessions_served += 1
        link = StreamLink(session, conn.fileno(), lambda: conn.recv(4096), conn.send, self.stopping)
        try:
            link.run()
        finally:
            conn.close()

    def stop(self) -> None:
        """Close the port and any client."""
        self.stopping.set()
        for t in (self._thread, self._client_thread):
            if t is not None and t.is_alive():
                t.join(timeout=2.0)
        if self._listener is not None:
            self._listener.close()


class ArcosPtyServer:
    """A robot served on a pseudo-terminal: open `device_path` with pyserial (any baud) to talk ARCOS."""

    def __init__(self, sim: Simulation, robot_id: str) -> None:
        self.sim = sim
        self.robot_id = robot_id
        self.counters: Counter[str] = Counter()
        self.stopping = threading.Event()
        self.master_fd, self.slave_fd = os.openpty()
        tty.setraw(self.slave_fd)  # no echo or line editing before the client configures the port
        os.set_blocking(self.master_fd, False)
        self.device_path = os.ttyname(self.slave_fd)
        self._thread: threading.Thread | None = None

    def start(self) -> ArcosPtyServer:
        """Start serving; returns self. Clients come and go; each new handshake starts a new session."""
        self._thread = threading.Thread(target=self._run, name=f"arcos-pty-{self.robot_id}", daemon=True)
        self._thread.start()
        return self

    def _run(self) -> None:
        session = ArcosSession(self.sim, self.robot_id, self.counters, source=f"pty {self.device_path}")
        link = StreamLink(
            session,
            self.master_fd,
            lambda: os.read(self.master_fd, 4096),
            lambda b: os.write(self.master_fd, b),
            self.stopping,
            eof_ends=False,
        )
        link.run()

    def stop(self) -> None:
        """Stop serving and close the pty."""
        self.stopping.set()
        if self._thread is not None and self._thread.is_alive():
            self._thread.join(timeout=2.0)
        for fd in (self.master_fd, self.slave_fd):
            with contextlib.suppress(OSError):
                os.close(fd)
