"""The recording core: (key, payload bytes, receive time) in, MCAP files out.

Layout of a file (see README):
- one channel per (key, model), topic = the key, `intercept.role=bus` in its metadata, holding the payload bytes
  exactly as they were on the bus: JSON messages with message encoding `json` and a `jsonschema` schema from
  our models; camera frames in their own binary encoding (`x-intercept-frame`). Replay reads only these.
- derived Foxglove views, topic = `<key>#image` / `<key>#pose` (`#` cannot occur in a zenoh key), role `view`.
- log_time = receive time (made non-decreasing), publish_time = the message's own `stamp_ns`.
- zstd chunks with chunk and message indexes, statistics and summary; metadata `intercept` (deployment,
  versions, part number) and the attached files in every part, so each part stands alone.
A new part starts when the current one reaches `split_bytes` on disk or spans `split_ns` of log time.
"""

from __future__ import annotations

import mimetypes
import time
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import BinaryIO

from mcap.writer import CompressionType, Writer

from schemas.keys import Keys
from services.recorder import catalog, foxglove

ROLE = "intercept.role"
SOURCE_KEY = "intercept.key"
PROFILE = "intercept"
METADATA_NAME = "intercept"
CHUNK_BYTES = 4 << 20


@dataclass(frozen=True)
class Attachment:
    """A file stored in every part of a recording (prior map, robot parameters)."""

    name: str
    media_type: str
    data: bytes
    create_time_ns: int

    @classmethod
    def from_file(cls, path: str | Path) -> Attachment:
        """Read a file to attach; its media type follows its suffix."""
        p = Path(path)
        media = {".yaml": "application/yaml", ".yml": "application/yaml"}.get(p.suffix.lower())
        media = media or mimetypes.guess_type(p.name)[0] or "application/octet-stream"
        return cls(p.name, media, p.read_bytes(), p.stat().st_mtime_ns)


@dataclass(frozen=True)
class RecordingOptions:
    """Where and how to record."""

    out_dir: Path
    deployment: str = "intercept"
    split_bytes: int | None = None
    split_ns: int | None = None
    views: bool = True
    chunk_bytes: int = CHUNK_BYTES
    metadata: dict[str, str] = field(default_factory=dict)
    attachments: tuple[Attachment, ...] = ()


@dataclass
class RecordingStats:
    """What a recording has taken in so far."""

    messages: int = 0
    payload_bytes: int = 0
    views: int = 0
    view_errors: int = 0
    dropped: Counter = field(default_factory=Counter)
    per_key: Counter = field(default_factory=Counter)


class _Part:
    """One open MCAP file."""

    def __init__(self, path: Path, options: RecordingOptions, index: int, first_log_ns: int):
        self.path = path
        self.partial = path.with_name(path.name + ".part")
        self.stream: BinaryIO = open(self.partial, "wb")  # noqa: SIM115 - closed in finish()
        self.writer = Writer(self.stream, chunk_size=options.chunk_bytes, compression=CompressionType.ZSTD)
        self.writer.start(profile=PROFILE, library="intercept-recorder")
        self.first_log_ns = first_log_ns
        self.schemas: dict[str, int] = {}
        self.channels: dict[tuple[str, str], int] = {}
        self.sequences: Counter = Counter()
        meta = {**options.metadata, "deployment": options.deployment, "part": str(index)}
        self.writer.add_metadata(METADATA_NAME, meta)
        for att in options.attachments:
            self.writer.add_attachment(
                create_time=att.create_time_ns,
                log_time=first_log_ns,
                name=att.name,
                media_type=att.media_type,
                data=att.data,
            )

    def channel(self, topic: str, schema: tuple[str, str, bytes], encoding: str, meta: dict[str, str]) -> int:
        """The channel id of a topic with this schema, registering both on first use."""
        name, schema_encoding, data = schema
        cid = self.channels.get((topic, name))
        if cid is None:
            sid = self.schemas.get(name)
            if sid is None:
                sid = self.schemas[name] = self.writer.register_schema(name, schema_encoding, data)
            cid = self.channels[(topic, name)] = self.writer.register_channel(topic, encoding, sid, meta)
        return cid

    def add(self, cid: int, log_ns: int, publish_ns: int, data: bytes) -> None:
        """Append one message to a channel."""
        seq = self.sequences[cid]
        self.sequences[cid] = seq + 1
        self.writer.add_message(cid, log_ns, data, publish_ns, seq & 0xFFFFFFFF)

    def size_bytes(self) -> int:
        """Bytes on disk so far (completed chunks)."""
        return self.stream.tell()

    def finish(self) -> Path:
        """Write the summary, close the file and give it its final name."""
        self.writer.finish()
        self.stream.close()
        self.partial.replace(self.path)
        return self.path


class Recording:
    """Writes bus messages to a sequence of MCAP parts."""

    def __init__(self, options: RecordingOptions, keys: Keys):
        self.options = options
        self.keys = keys
        self.stats = RecordingStats()
        self.files: list[Path] = []
        self._part: _Part | None = None
        self._last_log_ns = 0
        self._name_stamp: str | None = None

    def write(self, key: str, payload: bytes, receive_ns: int) -> str | None:
        """Record one payload received at `receive_ns`; returns None, or why it was dropped."""
        try:
            message = catalog.identify(self.keys, key, payload)
        except ValueError as exc:
            reason = str(exc)
            self.stats.dropped[reason.split(":")[0][:80]] += 1
            return reason
        log_ns = max(receive_ns, self._last_log_ns)
        self._last_log_ns = log_ns
        part = self._part_for(log_ns)
        model = type(message)
        cid = part.channel(
            key,
            catalog.schema_record(model),
            catalog.message_encoding(model),
            {ROLE: "bus", SOURCE_KEY: key},
        )
        part.add(cid, log_ns, message.stamp_ns, payload)
        self.stats.messages += 1
        self.stats.payload_bytes += len(payload)
        self.stats.per_key[key] += 1
        if self.options.views:
            self._write_views(part, key, message, log_ns)
        return None

    def _write_views(self, part: _Part, key: str, message: catalog.Message, log_ns: int) -> None:
        try:
            derived = foxglove.views(message)
        except ValueError:
            self.stats.view_errors += 1
            return
        for suffix, type_name, data in derived:
            schema = (type_name, "jsonschema", foxglove.schema_bytes(type_name))
            cid = part.channel(f"{key}#{suffix}", schema, "json", {ROLE: "view", SOURCE_KEY: key})
            part.add(cid, log_ns, message.stamp_ns, data)
            self.stats.views += 1

    def _part_for(self, log_ns: int) -> _Part:
        part = self._part
        if part is not None:
            too_big = self.options.split_bytes is not None and part.size_bytes() >= self.options.split_bytes
            too_long = (
                self.options.split_ns is not None and log_ns - part.first_log_ns >= self.options.split_ns
            )
            if too_big or too_long:
                self.files.append(part.finish())
                part = None
        if part is None:
            if self._name_stamp is None:
                self._name_stamp = time.strftime("%Y%m%dT%H%M%SZ", time.gmtime(log_ns / 1e9))
            index = len(self.files)
            name = f"{self.options.deployment}-{self._name_stamp}-{index:03d}.mcap"
            self.options.out_dir.mkdir(parents=True, exist_ok=True)
            part = self._part = _Part(self.options.out_dir / name, self.options, index, log_ns)
        return part

    def current_file(self) -> Path | None:
        """The part being written (under its final name), if any."""
        return self._part.path if self._part is not None else None

    def close(self) -> list[Path]:
        """Finish the open part; returns every file written."""
        if self._part is not None:
            self.files.append(self._part.finish())
            self._part = None
        return list(self.files)
