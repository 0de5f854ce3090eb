"""What is wrong with a service's settings, one line per problem: for a service that cannot start
(`run_service`: exit 2 before the bus is opened) and for `intercept config check MANIFEST`.

    setting map_file is required (set it in the config file or INTERCEPT_LOCALIZER_MAP_FILE)
    setting port = 70000: Input should be less than or equal to 65535 (the config file or INTERCEPT_...)
    unknown setting prot (did you mean port?)
    setting map_file: cannot read site.map.yaml: No such file or directory (the config file or INTERCEPT_...)

Settings naming a file the service reads at start (`json_schema_extra={"file": ...}`, see settings_doc.py)
are checked for the file too: that it exists and can be read.
"""

from __future__ import annotations

import contextlib
import difflib
import os
import re
from collections.abc import Iterator
from pathlib import Path
from typing import Any, TypeVar

from pydantic import BaseModel, ValidationError
from pydantic_settings import SettingsError as PydanticSettingsError

from schemas.robot_model import robot_model_path
from services.runtime.errors import UserError
from services.runtime.settings import ServiceSettings, SettingsFileError, read_yaml_mapping
from services.runtime.settings_doc import env_name, extra, item_model, nested_model

T = TypeVar("T", bound=BaseModel)


class SettingsProblem(UserError):
    """Settings a service cannot start with; `lines` says why, one line per problem."""

    def __init__(self, lines: list[str]) -> None:
        super().__init__(lines)


def load_model_file(path: str | Path, model: type[T], noun: str, data: dict[str, Any] | None = None) -> T:
    """The YAML file at `path` validated as `model` (a manifest, a site, a world); `data` instead of the
    file's own mapping when the caller has read it already. Raises UserError with one line per problem, each
    starting with the file: `site.yaml: manifest field name is required`."""
    if data is None:
        data = read_yaml_mapping(path)
    try:
        return model.model_validate(data)
    except ValidationError as exc:
        raise UserError([f"{path}: {line}" for line in validation_lines(exc, model, None, noun)]) from None


def load_checked(
    settings_cls: type[ServiceSettings],
    service: str,
    path: str | Path | None = None,
    values: dict[str, Any] | None = None,
    *,
    check_files: bool = True,
    base_dir: Path | None = None,
) -> ServiceSettings:
    """`settings_cls.load(service, path, values)`, and the files its settings name readable (relative paths
    from `base_dir`, default the working directory); raises SettingsProblem."""
    try:
        settings = settings_cls.load(service, path, values)
    except SettingsFileError as exc:
        raise SettingsProblem([str(exc)]) from None
    except ValidationError as exc:
        raise SettingsProblem(validation_lines(exc, settings_cls, service)) from None
    except PydanticSettingsError as exc:  # e.g. an environment variable that is not valid JSON for a list
        raise SettingsProblem([_source_line(str(exc), service)]) from None
    if check_files:
        lines = file_lines(settings, service, base_dir)
        if lines:
            raise SettingsProblem(lines)
    return settings


def _source_line(text: str, service: str) -> str:
    """pydantic-settings' "error parsing value for field "zones" from source "EnvSettingsSource"" as a line
    naming the setting and its environment variable."""
    found = re.match(r'error parsing value for field "(\w+)" from source "(\w+)"', text)
    if found is None:
        return text.splitlines()[0]
    name = found.group(1)
    return f"setting {name}: {env_name(service, [name])} is not valid JSON for it"


def validation_lines(
    exc: ValidationError, model: type[BaseModel], service: str | None, noun: str = "setting"
) -> list[str]:
    """One line per error of a model's validation: a service's settings (naming the environment variable
    of each), or, with `service` None, another file's model such as a manifest (`noun` "manifest field")."""
    errors = exc.errors()
    return [_error_line(error, model, service, noun) for error in errors if not _consequence(error, errors)]


def _consequence(error: dict[str, Any], errors: list[dict[str, Any]]) -> bool:
    """Whether `error` only follows from another: a list too short because an item inside it failed."""
    loc = tuple(error["loc"])
    return error["type"] == "too_short" and any(
        tuple(other["loc"])[: len(loc)] == loc and len(other["loc"]) > len(loc) for other in errors
    )


def _error_line(error: dict[str, Any], model: type[BaseModel], service: str | None, noun: str) -> str:
    loc = tuple(error["loc"])
    unknown = error["type"] == "extra_forbidden" and bool(loc)
    names, fields_only, owner, env_path = _setting_path(model, loc[:-1] if unknown else loc)
    env = env_name(service, env_path) if env_path and service is not None else None
    if unknown:
        known = list(owner.model_fields) if owner is not None else []
        close = difflib.get_close_matches(str(loc[-1]), known, n=1)
        hint = f" (did you mean {'.'.join([*names, close[0]])}?)" if close else ""
        return f"unknown {noun} {'.'.join([*names, str(loc[-1])])}{hint}"
    dotted = ".".join(names)
    if error["type"] == "missing" and fields_only:
        return f"{noun} {dotted} is required" + (f" (set it in the config file or {env})" if env else "")
    value = None if error["type"] == "missing" else _short(error.get("input"))
    shown = f" = {value}" if value is not None else ""
    where = f" (the config file or {env})" if env else ""
    return f"{noun} {dotted}{shown}: {error['msg']}{where}"


def _setting_path(
    model: type[BaseModel], loc: tuple
) -> tuple[list[str], bool, type[BaseModel] | None, list[str]]:
    """For an error's location: (its parts naming the setting, list indices and dict keys as strings;
    whether every part is a model's field; the model the location ends in, if any; the fields up to the
    first index or key, which name the environment variable). Parts pydantic adds for a union's members
    (`int`, `literal['a']`, `function-after[...]`) are left out."""
    names: list[str] = []
    env_path: list[str] = []
    fields_only = True
    current: type[BaseModel] | None = model
    items: type[BaseModel] | None = None
    for part in loc:
        if current is not None:
            if isinstance(part, str) and part in current.model_fields:
                annotation = current.model_fields[part].annotation
                names.append(part)
                if fields_only:
                    env_path.append(part)
                current, items = nested_model(annotation), item_model(annotation)
            # anything else at a model is a union member's tag
            continue
        if isinstance(part, int):
            names.append(str(part))
            fields_only = False
            current, items = items, None
        elif isinstance(part, str) and not _is_union_tag(part):
            names.append(part)  # a dict's key
            fields_only = False
    return names, fields_only, current, env_path


def _is_union_tag(part: str) -> bool:
    return "[" in part or part in ("int", "float", "str", "bool", "none", "list", "dict", "tuple")


def _short(value: object, limit: int = 60) -> str | None:
    if isinstance(value, dict):
        return None
    text = repr(value)
    return text if len(text) <= limit else text[: limit - 3] + "..."


def file_lines(settings: BaseModel, service: str, base_dir: Path | None = None) -> list[str]:
    """One line per file a setting names that cannot be read (settings marked `file` in json_schema_extra)."""
    lines = []
    for name, info in type(settings).model_fields.items():
        kind = extra(info).get("file")
        if kind is None:
            continue
        for value in _values(getattr(settings, name)):
            problem = _file_problem(kind, str(value), base_dir)
            if problem:
                lines.append(f"setting {name}: {problem} (the config file or {env_name(service, [name])})")
    return lines


def _values(value: object) -> list[object]:
    if value is None:
        return []
    if isinstance(value, dict):
        return list(value.values())
    if isinstance(value, list | tuple):
        return list(value)
    return [value]


def _file_problem(kind: str, value: str, base_dir: Path | None) -> str | None:
    if kind == "robot_model":
        try:
            path = robot_model_path(value, base_dir)
        except FileNotFoundError as exc:
            return str(exc)
    else:
        path = Path(value)
        if base_dir is not None and not path.is_absolute():
            path = base_dir / path
    try:
        with open(path, "rb"):
            pass
    except OSError as exc:
        return f"cannot read {value}: {exc.strerror or exc}"
    return None


@contextlib.contextmanager
def environment(env: dict[str, str]) -> Iterator[None]:
    """`os.environ` replaced by `env` for the duration (settings read the environment when loaded)."""
    saved = dict(os.environ)
    os.environ.clear()
    os.environ.update(env)
    try:
        yield
    finally:
        os.environ.clear()
        os.environ.update(saved)
