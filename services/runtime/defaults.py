"""Settings that share the core's defaults instead of repeating them.

A service's `Settings` field that feeds a core parameter takes its default from the core:
`k: float = Field(default=default_of(W4Params, "k"), ...)`. The value is then written once, in the core,
which stays free of the adapter. `overrides_model` makes a model of optional overrides of a core model's
fields (the localizer's filter profiles).
"""

from __future__ import annotations

import dataclasses
import inspect
from collections.abc import Callable
from typing import Any

from pydantic import BaseModel, ConfigDict, create_model
from pydantic.fields import FieldInfo


def default_of(owner: type | Callable[..., Any], name: str) -> Any:
    """The default of `owner`'s field or keyword parameter `name`.

    `owner` is a dataclass (a field's default, or a fresh value of its default_factory), a pydantic model
    (a field's default), or a function or class whose `__init__` has the keyword parameter `name`.
    Raises LookupError when there is no such field or it has no default."""
    if dataclasses.is_dataclass(owner):
        for f in dataclasses.fields(owner):
            if f.name == name:
                if f.default is not dataclasses.MISSING:
                    return f.default
                if f.default_factory is not dataclasses.MISSING:
                    return f.default_factory()
                raise LookupError(f"{owner.__name__}.{name} has no default")
        raise LookupError(f"{owner.__name__} has no field {name!r}")
    if isinstance(owner, type) and issubclass(owner, BaseModel):
        field = owner.model_fields.get(name)
        if field is None:
            raise LookupError(f"{owner.__name__} has no field {name!r}")
        if field.is_required():
            raise LookupError(f"{owner.__name__}.{name} has no default")
        return field.get_default(call_default_factory=True)
    target = owner.__init__ if isinstance(owner, type) else owner
    param = inspect.signature(target).parameters.get(name)
    where = getattr(owner, "__qualname__", repr(owner))
    if param is None:
        raise LookupError(f"{where} has no parameter {name!r}")
    if param.default is inspect.Parameter.empty:
        raise LookupError(f"{where}: parameter {name!r} has no default")
    return param.default


def overrides_model(name: str, base: type[BaseModel], unset: Callable[[str], str]) -> type[BaseModel]:
    """A model with every field of `base` (type, bounds, description, unit), each optional: a field left out
    is not an override (`model_dump(exclude_unset=True)` gives the overrides given). `unset(field)` says in
    the documentation what that field left out means, e.g. "the profile's (paper 1000, default 3000)"."""
    fields: dict[str, Any] = {}
    for field_name, info in base.model_fields.items():
        extra = dict(info.json_schema_extra) if isinstance(info.json_schema_extra, dict) else {}
        extra["default_text"] = unset(field_name)
        fields[field_name] = (
            info.annotation,
            FieldInfo.merge_field_infos(info, default=None, json_schema_extra=extra),
        )
    return create_model(
        name,
        __config__=ConfigDict(extra="forbid", frozen=True),
        __doc__=f"Overrides of {base.__name__} fields; a field left out is not overridden.",
        **fields,
    )
