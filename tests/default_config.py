"""Regression checks of each service's defaults: the settings and the core configuration they build.

`tests/<service>/default_config.json` holds the values the default settings gave, and the core configuration
built from them, when the settings became the one source of defaults; each service's `test_settings.py`
compares today's against them. A default changed on purpose: update the file in the same commit.
"""

from __future__ import annotations

import dataclasses
import importlib
import json
import os
from pathlib import Path
from typing import Any

import pytest

TESTS = Path(__file__).resolve().parent


def plain(obj: Any) -> Any:
    """`obj` as JSON values: dataclasses and pydantic models as dicts, tuples as lists, paths as strings."""
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return {f.name: plain(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
    if hasattr(obj, "model_dump"):
        return plain(obj.model_dump())
    if isinstance(obj, dict):
        return {str(k): plain(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [plain(v) for v in obj]
    if isinstance(obj, Path):
        return str(obj)
    return obj


def snapshot(service: str) -> dict[str, Any]:
    """The recorded defaults of a service: {"settings": ..., "core": ...}."""
    return json.loads((TESTS / service / "default_config.json").read_text(encoding="utf-8"))


def default_settings(service: str, monkeypatch: pytest.MonkeyPatch, **required: Any) -> Any:
    """The service's settings from its defaults (no file; its environment variables removed), plus the
    `required` values (settings without a default)."""
    prefix = f"INTERCEPT_{service.upper()}_"
    for name in list(os.environ):
        if name.startswith(prefix):
            monkeypatch.delenv(name)
    adapter = importlib.import_module(f"services.{service}.adapter")
    return adapter.Settings.load(service, values=required)
