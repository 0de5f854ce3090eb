"""The replay core: read the bus channels of recordings in order, select, remap and schedule them.

No clock here: `due_offset_ns` says when (relative to the replay's start) each message is due; the shell
(`replay.py`) sleeps and publishes.
"""

from __future__ import annotations

import heapq
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path

import zenoh
from mcap.exceptions import McapError
from mcap.reader import make_reader
from pydantic import TypeAdapter, ValidationError

from schemas.keys import Keys
from schemas.messages import CameraFrame, Id
from services.recorder import catalog
from services.recorder.recording import ROLE

_ID = TypeAdapter(Id)
#: Payload fields that carry a camera or robot id (at any depth), rewritten by a remap.
ID_FIELDS = ("cam_id", "robot_id")


@dataclass(frozen=True)
class TapeMessage:
    """One recorded bus message."""

    key: str
    payload: bytes
    log_ns: int
    publish_ns: int


def recording_span_ns(files: Iterable[Path]) -> tuple[int, int]:
    """(first, last) log time over the recordings' summaries; raises ValueError for a file without one or
    one that is not MCAP."""
    first, last = None, None
    for path in files:
        with open(path, "rb") as f:
            try:
                summary = make_reader(f).get_summary()
            except McapError as exc:
                raise ValueError(f"{path}: not a readable MCAP recording ({exc})") from None
        if summary is None or summary.statistics is None:
            raise ValueError(f"{path}: no MCAP summary (was the recording finished?)")
        stats = summary.statistics
        if stats.message_count == 0:
            continue
        first = stats.message_start_time if first is None else min(first, stats.message_start_time)
        last = stats.message_end_time if last is None else max(last, stats.message_end_time)
    if first is None or last is None:
        raise ValueError("the recordings hold no messages")
    return first, last


def recorded_keys(files: Iterable[Path]) -> list[str]:
    """The keys of the recordings' bus channels (views excluded), sorted."""
    keys: set[str] = set()
    for path in files:
        with open(path, "rb") as f:
            summary = make_reader(f).get_summary()
        if summary is not None:
            keys.update(c.topic for c in summary.channels.values() if c.metadata.get(ROLE) == "bus")
    return sorted(keys)


def _read_file(path: Path, order: int, start_ns: int | None, end_ns: int | None) -> Iterator[tuple]:
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        topics = None
        if summary is not None:
            topics = [c.topic for c in summary.channels.values() if c.metadata.get(ROLE) == "bus"]
            if not topics:
                return
        for n, (_schema, channel, msg) in enumerate(
            reader.iter_messages(
                topics=topics, log_time_order=True, starting_at=start_ns, ending_before=end_ns
            )
        ):
            if channel.metadata.get(ROLE) != "bus":
                continue
            yield (
                msg.log_time,
                order,
                n,
                TapeMessage(channel.topic, msg.data, msg.log_time, msg.publish_time),
            )


def read_tape(
    files: list[Path], start_ns: int | None = None, end_ns: int | None = None
) -> Iterator[TapeMessage]:
    """The bus messages of `files` (parts of one recording, or several) merged in log-time order; within a
    file, file order. `start_ns`/`end_ns` bound log time (inclusive, exclusive)."""
    streams = [_read_file(p, i, start_ns, end_ns) for i, p in enumerate(files)]
    for _log, _order, _n, message in heapq.merge(*streams):
        yield message


class KeyFilter:
    """Keeps keys matching any of the given zenoh key expressions (all keys when none)."""

    def __init__(self, exprs: list[str] | None):
        self._exprs = [zenoh.KeyExpr(e) for e in exprs or []]
        self._cache: dict[str, bool] = {}

    def __call__(self, key: str) -> bool:
        if not self._exprs:
            return True
        hit = self._cache.get(key)
        if hit is None:
            k = zenoh.KeyExpr(key)
            hit = self._cache[key] = any(e.intersects(k) for e in self._exprs)
        return hit


# (family, leaf) -> the Keys method that builds such a key from one id
_CAM_LEAVES = {"frame": "frame", "detections": "detections", "mask": "mask", "command": "detector_command"}
_ROBOT_LEAVES = {leaf: leaf for leaf in ("odom", "sonar", "cmd_vel", "estop", "pose", "particles", "nav")}
_MAP_LEAVES = {"lookup": "lookup", "sample": "sample", "coverage": "coverage"}
_LEAVES = {"cam": _CAM_LEAVES, "robot": _ROBOT_LEAVES, "map": _MAP_LEAVES}


class Remap:
    """Renames camera/robot ids: in keys (built again with `Keys`) and, unless `keys_only`, in the payload's
    `cam_id`/`robot_id` fields at any depth (a remapped message is re-encoded, so it is no longer
    byte-identical; messages the remap does not touch are sent as recorded)."""

    def __init__(self, keys: Keys, pairs: dict[str, str], keys_only: bool = False):
        for old, new in pairs.items():
            for value in (old, new):
                try:
                    _ID.validate_python(value)
                except ValidationError:
                    raise ValueError(f"remap {old}={new}: {value!r} is not a valid id") from None
        self.keys = keys
        self.pairs = dict(pairs)
        self.keys_only = keys_only

    def key(self, key: str) -> str:
        """The key with remapped ids (unchanged when no id in it is remapped)."""
        if not self.pairs:
            return key
        try:
            parts = self.keys.parse(key)
        except ValueError:
            return key
        family = parts[0]
        if len(parts) == 3 and family in _LEAVES and parts[1] in self.pairs and parts[2] in _LEAVES[family]:
            return getattr(self.keys, _LEAVES[family][parts[2]])(self.pairs[parts[1]])
        if len(parts) == 2 and family == "target" and parts[1] in self.pairs:
            return self.keys.target(self.pairs[parts[1]])
        if len(parts) == 3 and family == "health" and parts[2] in self.pairs:
            return self.keys.health(parts[1], self.pairs[parts[2]])
        if family == "sim" and len(parts) > 2 and parts[1] == "truth":
            return self.keys.truth(*(self.pairs.get(p, p) for p in parts[2:]))
        return key

    def payload(self, key: str, payload: bytes) -> bytes:
        """The payload with remapped id fields (the same bytes when nothing changes)."""
        if not self.pairs or self.keys_only:
            return payload
        message = catalog.identify(self.keys, key, payload)
        if isinstance(message, CameraFrame):
            new = self.pairs.get(message.cam_id)
            return payload if new is None else message.model_copy(update={"cam_id": new}).encode()
        data = message.model_dump(mode="json")
        changed = _rename_ids(data, self.pairs)
        if not changed:
            return payload
        return type(message).model_validate(data).encode()

    def apply(self, message: TapeMessage) -> TapeMessage:
        """The message under this remap."""
        if not self.pairs:
            return message
        return TapeMessage(
            self.key(message.key),
            self.payload(message.key, message.payload),
            message.log_ns,
            message.publish_ns,
        )


def _rename_ids(data: object, pairs: dict[str, str]) -> bool:
    changed = False
    if isinstance(data, dict):
        for field, value in data.items():
            if field in ID_FIELDS and isinstance(value, str) and value in pairs:
                data[field] = pairs[value]
                changed = True
            else:
                changed |= _rename_ids(value, pairs)
    elif isinstance(data, list):
        for item in data:
            changed |= _rename_ids(item, pairs)
    return changed


def parse_remap(items: list[str]) -> dict[str, str]:
    """`["cam0=cam9", ...]` -> {"cam0": "cam9"}; ValueError for a malformed item."""
    pairs: dict[str, str] = {}
    for item in items:
        old, sep, new = item.partition("=")
        if not sep or not old or not new:
            raise ValueError(f"--remap {item!r}: expected OLD=NEW, e.g. cam0=cam9")
        pairs[old] = new
    return pairs


def due_offset_ns(log_ns: int, first_log_ns: int, rate: float) -> int:
    """When a message recorded at `log_ns` is due, relative to the replay's start, at `rate` × speed."""
    return int((log_ns - first_log_ns) / rate)
