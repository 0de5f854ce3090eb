"""What a service's settings are: one row per field (nested fields dotted), for `intercept config show` and
the generated parameter reference (`intercept config reference`, deploy/PARAMETERS.md).

A field documents itself where it is declared: `description`, bounds (`gt`, `ge`, `lt`, `le`, lengths),
and in `json_schema_extra` its `unit` (SI or pixels, e.g. `{"unit": "s"}`), `file` (the setting names a file
the service reads at start: `"path"`, or `"robot_model"` for a name in deploy/robots or a path) and
`default_text` (what a field left out means, when that is not a value).
"""

from __future__ import annotations

import json
import types
import typing
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import annotated_types
from pydantic import BaseModel
from pydantic.fields import FieldInfo
from pydantic_core import to_jsonable_python

REQUIRED = "required"


@dataclass(frozen=True)
class SettingDoc:
    """One setting as the documentation shows it."""

    name: str
    """dotted for nested fields; `zones[].name` for a field of a list's items"""
    type: str
    default: Any
    """JSON value of the default (None for null); meaningless when `required`"""
    required: bool
    default_text: str | None
    """shown instead of the default, e.g. "the profile's" (None: the default's value)"""
    unit: str | None
    bounds: str
    description: str
    env: str | None
    """the environment variable that sets it (None for fields of a list's items)"""

    def default_shown(self) -> str:
        """The default as the tables show it: `required`, the default_text, or the value as JSON."""
        if self.required:
            return REQUIRED if self.env is not None else f"{REQUIRED} in each item"
        if self.default_text is not None:
            return self.default_text
        return json.dumps(self.default)


def env_prefix(service: str) -> str:
    """`INTERCEPT_<SERVICE>_`: the prefix of a service's environment variables."""
    return f"INTERCEPT_{service.upper().replace('-', '_')}_"


def env_name(service: str, path: list[str]) -> str:
    """The environment variable of a (nested) setting: `INTERCEPT_LOCALIZER_OVERRIDES__N_PARTICLES`."""
    return env_prefix(service) + "__".join(p.upper() for p in path)


def extra(info: FieldInfo) -> dict[str, Any]:
    """A field's `json_schema_extra` as a dict (empty when none)."""
    return dict(info.json_schema_extra) if isinstance(info.json_schema_extra, dict) else {}


def setting_docs(model: type[BaseModel], service: str) -> list[SettingDoc]:
    """Every setting of `model`, in declaration order; nested models' fields dotted."""
    return list(_walk(model, service, [], env=True))


def _walk(model: type[BaseModel], service: str, path: list[str], env: bool) -> typing.Iterator[SettingDoc]:
    for name, info in model.model_fields.items():
        here = [*path, name]
        nested = nested_model(info.annotation)
        if nested is not None:  # a nested model: its fields, not the container
            yield from _walk(nested, service, here, env)
            continue
        yield _doc(info, service, here, env)
        item = item_model(info.annotation)
        if item is not None:  # a list of models: the list, then its items' fields
            yield from _walk(item, service, [*here[:-1], here[-1] + "[]"], env=False)


def _doc(info: FieldInfo, service: str, path: list[str], env: bool) -> SettingDoc:
    more = extra(info)
    required = info.is_required()
    default = None if required else to_jsonable_python(info.get_default(call_default_factory=True))
    return SettingDoc(
        name=".".join(path),
        type=type_name(info.annotation),
        default=default,
        required=required,
        default_text=more.get("default_text"),
        unit=more.get("unit"),
        bounds=bounds_text(info),
        description=(info.description or "").strip(),
        env=env_name(service, path) if env else None,
    )


def nested_model(annotation: Any) -> type[BaseModel] | None:
    """The model a field holds (also when optional), or None."""
    args = [a for a in typing.get_args(annotation) if a is not type(None)]
    if typing.get_origin(annotation) in (typing.Union, types.UnionType) and len(args) == 1:
        annotation = args[0]
    return annotation if isinstance(annotation, type) and issubclass(annotation, BaseModel) else None


def item_model(annotation: Any) -> type[BaseModel] | None:
    """The model of a list's items (`list[ZoneSetting]`), or None."""
    if typing.get_origin(annotation) in (list, tuple):
        args = typing.get_args(annotation)
        if len(args) == 1 or (len(args) == 2 and args[1] is Ellipsis):
            return nested_model(args[0])
    return None


def type_name(annotation: Any) -> str:
    """A short readable name of a type: `float`, `int | None`, `list[str]`, `"explore" | "random"`."""
    if annotation is None or annotation is type(None):
        return "null"
    origin = typing.get_origin(annotation)
    args = typing.get_args(annotation)
    if origin is typing.Annotated:
        return type_name(args[0])
    if origin is typing.Literal:
        return " | ".join(json.dumps(a) for a in args)
    if origin in (typing.Union, types.UnionType):
        return " | ".join(type_name(a) for a in args)
    if origin is not None:
        name = getattr(origin, "__name__", str(origin))
        inner = ", ".join("..." if a is Ellipsis else type_name(a) for a in args)
        return f"{name}[{inner}]" if args else name
    if isinstance(annotation, type):
        return "path" if issubclass(annotation, Path) else annotation.__name__
    return str(annotation)


_BOUNDS = (
    (annotated_types.Gt, "gt", "> {}"),
    (annotated_types.Ge, "ge", ">= {}"),
    (annotated_types.Lt, "lt", "< {}"),
    (annotated_types.Le, "le", "<= {}"),
    (annotated_types.MinLen, "min_length", "length >= {}"),
    (annotated_types.MaxLen, "max_length", "length <= {}"),
)


def bounds_text(info: FieldInfo) -> str:
    """A field's bounds, e.g. `> 0, <= 100`; empty when it has none."""
    parts = []
    for item in info.metadata:
        for kind, attr, fmt in _BOUNDS:
            if isinstance(item, kind):
                parts.append(fmt.format(getattr(item, attr)))
    return ", ".join(parts)


def _settings_model(service: str) -> type[BaseModel]:
    from services.runtime.service import (
        load_adapter,
    )  # here: service.py imports settings_check, which imports this

    return load_adapter(service).Settings


def show_text(service: str) -> str:
    """`intercept config show SERVICE`: an aligned table of the service's settings."""
    model = _settings_model(service)
    docs = setting_docs(model, service)
    header = ("setting", "type", "default", "unit", "range", "description")
    rows = [header] + [
        (d.name, d.type, d.default_shown(), d.unit or "", d.bounds, d.description) for d in docs
    ]
    widths = [max(len(r[i]) for r in rows) for i in range(len(header) - 1)]
    lines = [
        f"{service}: {_first_line(model.__doc__)}",
        f"from --config FILE, then the environment {env_prefix(service)}<SETTING> (nested: __)",
        "",
    ]
    for r in rows:
        lines.append("  ".join(c.ljust(w) for c, w in zip(r[:-1], widths, strict=True)) + "  " + r[-1])
    return "\n".join(line.rstrip() for line in lines) + "\n"


def show_json(service: str) -> str:
    """`intercept config show SERVICE --json`: {"service", "env_prefix", "settings": [{...}, ...]}."""
    docs = setting_docs(_settings_model(service), service)
    return json.dumps(
        {"service": service, "env_prefix": env_prefix(service), "settings": [asdict(d) for d in docs]},
        indent=1,
    )


def _first_line(text: str | None) -> str:
    return (text or "").strip().splitlines()[0] if text and text.strip() else ""


def _cell(text: str) -> str:
    """Plain text in a Markdown table cell: pipes escaped, `<` not taken for HTML."""
    return text.replace("|", "\\|").replace("<", "&lt;").replace("\n", " ")


def reference_markdown(services: tuple[str, ...]) -> str:
    """The parameter reference: a section per service, a table of its settings."""
    out = [
        "# Service settings",
        "",
        "<!-- Generated from each service's `Settings` by `intercept config reference deploy/PARAMETERS.md`"
        " (`make parameters`); a test fails when this file is stale. Edit the settings, not this file. -->",
        "",
        "Each service reads its settings from its YAML file (`intercept service NAME --id ID --config FILE`, or",
        "`config:` / `config_file:` in a manifest), then from environment variables",
        "`INTERCEPT_<SERVICE>_<SETTING>`, which win; a nested setting `a.b` is `INTERCEPT_<SERVICE>_A__B`.",
        "A **required** setting has no default: the service does not start without it. Relative paths are",
        "relative to the service's working directory (the repository for `intercept up`).",
        "`intercept config show SERVICE` prints a service's table; `intercept config check MANIFEST` checks",
        "every service config of a manifest.",
        "",
        "Services: " + ", ".join(f"[{s}](#{s})" for s in services) + ".",
    ]
    for service in services:
        model = _settings_model(service)
        out += [
            "",
            f"## {service}",
            "",
            f"{_first_line(model.__doc__)} Environment: `{env_prefix(service)}<SETTING>`.",
            "",
            "| setting | type | default | unit | range | description |",
            "| --- | --- | --- | --- | --- | --- |",
        ]
        for d in setting_docs(model, service):
            default = _code(d.default_shown())
            if d.required:
                default = "**required**" + (" in each item" if d.env is None else "")
            if d.default_text is not None:
                default = _cell(d.default_text)
            out.append(
                f"| `{d.name}` | {_code(d.type)} | {default} | {_cell(d.unit or '')} | {_cell(d.bounds)} | "
                f"{_cell(d.description)} |"
            )
    return "\n".join(out) + "\n"


def _code(text: str) -> str:
    """Code in a Markdown table cell (pipes escaped; inside backticks `<` is literal)."""
    return "`" + text.replace("|", "\\|").replace("\n", " ") + "`" if text else ""
