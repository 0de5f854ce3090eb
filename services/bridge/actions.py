"""What the link state machine (link.py, handshake.py) asks its driver to do and tells it, as small records.

The machine does no I/O: each call returns a list of these, in order. The driver (the adapter, or a test)
performs the I/O ones (`Open`, `Write`, `SetBaud`, `Close`) and acts on the outcomes (`Connected`, `Packets`,
`Lost`, `ConnectFailed`, `Note`).
"""

from __future__ import annotations

from dataclasses import dataclass

from services.bridge import arcos
from services.bridge.sip import RobotConfig


@dataclass(frozen=True)
class Handshake:
    """What the robot said about itself while connecting; `baud` is the line rate in use (None off serial)."""

    name: str
    robot_class: str
    subclass: str
    config: RobotConfig | None
    baud: int | None


# ---------------------------------------------------------------------------------------------- I/O


@dataclass(frozen=True, slots=True)
class Open:
    """Open the byte stream to `url` at `baud`; then call the link's `opened` or `open_failed`."""

    url: str
    baud: int


@dataclass(frozen=True, slots=True)
class Write:
    """Send these bytes (one ARCOS packet) on the open stream."""

    data: bytes


@dataclass(frozen=True, slots=True)
class SetBaud:
    """Change the open stream's line rate (what is queued goes out first); serial devices only."""

    baud: int


@dataclass(frozen=True, slots=True)
class Close:
    """Close the stream (idempotent)."""


# ---------------------------------------------------------------------------------------------- outcomes


@dataclass(frozen=True, slots=True)
class Connected:
    """The handshake completed; packets from the robot follow as `Packets`."""

    handshake: Handshake


@dataclass(frozen=True, slots=True)
class Packets:
    """Packets from a connected robot, from bytes received at `received_ns` (each packet also carries the
    stamp of the bytes that completed it), and the parser's drop reasons since the last `Packets`."""

    packets: list[arcos.Packet]
    received_ns: int
    drops: list[str]


@dataclass(frozen=True, slots=True)
class Lost:
    """A connected link ended (the stream broke, or the driver dropped it); a reconnect follows."""

    reason: str


@dataclass(frozen=True, slots=True)
class ConnectFailed:
    """A connection attempt failed (the stream did not open, or the handshake did not complete)."""

    reason: str


@dataclass(frozen=True, slots=True)
class Note:
    """Something worth one log line: `level` is "info" or "warning"."""

    level: str
    text: str


Action = Open | Write | SetBaud | Close | Connected | Packets | Lost | ConnectFailed | Note
