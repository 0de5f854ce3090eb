"""Typed service configuration: defaults that run, a YAML file on top, environment variables on top of that.

A service `foo` reads `INTERCEPT_FOO_<FIELD>` (nested fields with `__`), e.g. `INTERCEPT_BRIDGE_PORT=...`.
A setting without a default is required. settings_check.py turns what is wrong with a service's settings
into one line per problem; settings_doc.py documents them.
"""

from __future__ import annotations

import hashlib
from contextvars import ContextVar
from pathlib import Path
from typing import Any, Self

import yaml
from pydantic_settings import BaseSettings, PydanticBaseSettingsSource, SettingsConfigDict

from services.runtime.errors import UserError, yaml_line

_yaml_data: ContextVar[dict[str, Any] | None] = ContextVar("_yaml_data", default=None)


class _YamlData(PydanticBaseSettingsSource):
    def get_field_value(self, field, field_name):  # noqa: ANN001, ANN201 - pydantic-settings API
        return (_yaml_data.get() or {}).get(field_name), field_name, False

    def __call__(self) -> dict[str, Any]:
        return dict(_yaml_data.get() or {})


class SettingsFileError(UserError, ValueError):
    """A settings, manifest or world file that cannot be used: missing, unreadable, not YAML, not a mapping.
    The message is one line naming the file."""


def read_yaml_mapping(path: str | Path) -> dict[str, Any]:
    """The YAML mapping in the file at `path` (an empty file is an empty mapping); SettingsFileError else."""
    try:
        with open(path, encoding="utf-8") as f:
            loaded = yaml.safe_load(f)
    except OSError as exc:
        raise SettingsFileError(f"{path}: cannot read: {exc.strerror or exc}") from None
    except UnicodeDecodeError as exc:
        raise SettingsFileError(f"{path}: not UTF-8 text ({exc.reason} at byte {exc.start})") from None
    except yaml.YAMLError as exc:
        raise SettingsFileError(yaml_line(exc, path)) from None
    if loaded is None:
        return {}
    if not isinstance(loaded, dict):
        raise SettingsFileError(
            f"{path}: must be a YAML mapping (setting: value), not a {type(loaded).__name__}"
        )
    return loaded


class ServiceSettings(BaseSettings):
    """Base of every service's settings model."""

    model_config = SettingsConfigDict(extra="forbid", env_nested_delimiter="__", frozen=True)

    @classmethod
    def settings_customise_sources(
        cls,
        settings_cls: type[BaseSettings],
        init_settings: PydanticBaseSettingsSource,
        env_settings: PydanticBaseSettingsSource,
        dotenv_settings: PydanticBaseSettingsSource,
        file_secret_settings: PydanticBaseSettingsSource,
    ) -> tuple[PydanticBaseSettingsSource, ...]:
        return init_settings, env_settings, _YamlData(settings_cls)

    def digest(self) -> str:
        """A short hash of every field's value: which settings an instance runs with (logged at start,
        reported by evaluations)."""
        return hashlib.sha256(self.model_dump_json().encode()).hexdigest()[:16]

    @classmethod
    def load(cls, service: str, path: str | Path | None = None, values: dict[str, Any] | None = None) -> Self:
        """Settings from `values` (or the YAML file at `path`), with `INTERCEPT_<SERVICE>_*` env on top.

        Raises SettingsFileError for a file that cannot be read as a YAML mapping, pydantic's ValidationError
        (or pydantic-settings' SettingsError) for settings that are not valid."""
        data = dict(values or {})
        if path is not None:
            data = {**read_yaml_mapping(path), **data}
        token = _yaml_data.set(data)
        try:
            return cls(_env_prefix=f"INTERCEPT_{service.upper().replace('-', '_')}_")
        finally:
            _yaml_data.reset(token)
