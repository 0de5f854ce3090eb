"""Export one JSON Schema per bus message (`intercept schemas export DIR`)."""

from __future__ import annotations

import json
from pathlib import Path

from schemas.messages import ALL_MESSAGES, CameraFrame, Message

JSON_DIR = Path(__file__).resolve().parent / "json"


def schema_documents() -> dict[str, dict]:
    """File name -> JSON Schema document for every message model."""
    docs: dict[str, dict] = {}
    for model in ALL_MESSAGES:
        doc = model.model_json_schema(mode="serialization")
        doc["$id"] = f"https://intercept.invalid/schemas/{model.schema_name()}"
        doc["title"] = model.__name__
        doc["x-intercept-type"] = model.schema_name()
        doc["x-intercept-encoding"] = "json"
        if model is CameraFrame:
            doc["x-intercept-encoding"] = "binary"
            doc["description"] = (
                model.__doc__ or ""
            ).strip() + " This schema describes the JSON header; the pixels follow it as raw bytes."
        docs[f"{_file_stem(model)}.json"] = doc
    return docs


def _file_stem(model: type[Message]) -> str:
    return model.schema_name().removeprefix("intercept.").replace("/", ".v")


def export(directory: str | Path) -> list[Path]:
    """Write every schema document into `directory` (removing stale ones); returns the written paths."""
    out = Path(directory)
    out.mkdir(parents=True, exist_ok=True)
    docs = schema_documents()
    for stale in out.glob("*.json"):
        if stale.name not in docs:
            stale.unlink()
    written = []
    for name, doc in docs.items():
        path = out / name
        path.write_text(json.dumps(doc, indent=2, sort_keys=True) + "\n", encoding="utf-8")
        written.append(path)
    return written
