"""Which message model a recorded payload is, and the MCAP schema record for each model.

A payload names its model in its `type` field (binary camera frames by their magic); when it does not, the
key's family decides (`robot/<id>/odom` carries Odometry, ...).
"""

from __future__ import annotations

import functools
import json

from schemas.export import schema_documents
from schemas.keys import Keys
from schemas.messages import (
    ALL_MESSAGES,
    CameraFrame,
    CorrespondenceSample,
    Coverage,
    Detections,
    DetectorCommand,
    EStop,
    Event,
    Health,
    Message,
    NavigatorState,
    Odometry,
    ParticleCloud,
    PoseEstimate,
    Sonar,
    Target,
    VelocityCommand,
)
from services.runtime.bus import decode

BY_TYPE: dict[str, type[Message]] = {model.schema_name(): model for model in ALL_MESSAGES}

#: (family, leaf) of a three-part key `<family>/<id>/<leaf>` -> the model it carries.
_BY_LEAF: dict[tuple[str, str], type[Message]] = {
    ("cam", "frame"): CameraFrame,
    ("cam", "mask"): CameraFrame,
    ("cam", "detections"): Detections,
    ("cam", "command"): DetectorCommand,
    ("robot", "odom"): Odometry,
    ("robot", "sonar"): Sonar,
    ("robot", "cmd_vel"): VelocityCommand,
    ("robot", "estop"): EStop,
    ("robot", "pose"): PoseEstimate,
    ("robot", "particles"): ParticleCloud,
    ("robot", "nav"): NavigatorState,
    ("map", "sample"): CorrespondenceSample,
    ("map", "coverage"): Coverage,
}
#: Families whose every key carries one model: `target/<cam>`, `event/<kind>`, `health/<service>/<id>`.
_BY_FAMILY: dict[str, type[Message]] = {"target": Target, "event": Event, "health": Health}

#: MCAP message encoding of our binary camera frames (see `CameraFrame`): `ICF1`, header length, header, pixels.
FRAME_ENCODING = "x-intercept-frame"
#: Schema encoding for the frame channel: the schema is the JSON Schema of the frame's JSON header.
FRAME_SCHEMA_ENCODING = "x-intercept-frame-header-jsonschema"


def family_model(keys: Keys, key: str) -> type[Message] | None:
    """The model a key's family carries, or None when the key does not say."""
    try:
        parts = keys.parse(key)
    except ValueError:
        return None
    if parts[0] in _BY_FAMILY:
        return _BY_FAMILY[parts[0]]
    if len(parts) == 3:
        return _BY_LEAF.get((parts[0], parts[2]))
    return None


def identify(keys: Keys, key: str, payload: bytes) -> Message:
    """Validate a payload as the model it names (or its key's family carries); ValueError with a reason."""
    if payload[:4] == CameraFrame.MAGIC:
        return decode(CameraFrame, payload)
    guess = family_model(keys, key)
    if guess is not None and guess is not CameraFrame:
        try:
            return decode(guess, payload)
        except ValueError:
            pass  # the payload may name another model; look at its type field
    try:
        named = json.loads(payload).get("type")
    except (ValueError, UnicodeDecodeError, AttributeError):
        raise ValueError("payload is neither a camera frame nor a JSON object") from None
    model = BY_TYPE.get(named) if isinstance(named, str) else None
    if model is None:
        if guess is not None:
            return decode(guess, payload)  # raises with the validation reason
        raise ValueError(f"unknown message type {named!r}")
    return decode(model, payload)


@functools.cache
def schema_record(model: type[Message]) -> tuple[str, str, bytes]:
    """(schema name, schema encoding, schema data) of a model's channel."""
    documents = _documents()
    doc = documents[model.schema_name()]
    encoding = FRAME_SCHEMA_ENCODING if model is CameraFrame else "jsonschema"
    return model.schema_name(), encoding, json.dumps(doc, sort_keys=True).encode()


def message_encoding(model: type[Message]) -> str:
    """The MCAP message encoding of a model's payloads."""
    return FRAME_ENCODING if model is CameraFrame else "json"


_DOCS: dict[str, dict] = {}


def _documents() -> dict[str, dict]:
    if not _DOCS:
        for doc in schema_documents().values():
            _DOCS[doc["x-intercept-type"]] = doc
    return _DOCS
