"""default_of reads a core's default where it is written; overrides_model makes optional overrides."""

from __future__ import annotations

from dataclasses import dataclass, field

import pytest
from pydantic import BaseModel, Field, ValidationError

from services.runtime.defaults import default_of, overrides_model


@dataclass(frozen=True)
class _Params:
    cam_id: str
    k: float = 4.0
    robots: tuple[str, ...] = field(default_factory=lambda: ("r1",))


class _Model(BaseModel):
    n: int = Field(default=1000, ge=10, description="particles")
    mode: str = "a"
    off: float | None = 0.5


def _link(url: str, *, baud: int = 9600) -> None: ...


class _Link:
    def __init__(self, url: str, backoff_s: tuple[float, float] = (0.5, 5.0)) -> None: ...


def test_default_of_reads_dataclass_model_and_parameter_defaults() -> None:
    assert default_of(_Params, "k") == 4.0
    assert default_of(_Params, "robots") == ("r1",)
    assert default_of(_Model, "n") == 1000
    assert default_of(_link, "baud") == 9600
    assert default_of(_Link, "backoff_s") == (0.5, 5.0)


@pytest.mark.parametrize(
    ("owner", "name"),
    [(_Params, "cam_id"), (_Params, "nope"), (_Model, "nope"), (_link, "url"), (_Link, "x")],
)
def test_default_of_refuses_what_has_no_default(owner: object, name: str) -> None:
    with pytest.raises(LookupError):
        default_of(owner, name)  # type: ignore[arg-type]


def test_overrides_model_keeps_bounds_and_gives_only_the_fields_set() -> None:
    overrides = overrides_model("Overrides", _Model, lambda f: f"the base's {f}")
    assert overrides(n=20, off=None).model_dump(exclude_unset=True) == {"n": 20, "off": None}
    assert overrides().model_dump(exclude_unset=True) == {}
    assert overrides.model_fields["n"].description == "particles"
    assert overrides.model_fields["n"].json_schema_extra == {"default_text": "the base's n"}
    with pytest.raises(ValidationError):
        overrides(n=5)  # below the base's bound
    with pytest.raises(ValidationError):
        overrides(nn=50)  # not a field of the base
