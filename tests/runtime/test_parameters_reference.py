"""The committed settings reference (deploy/PARAMETERS.md) is the one the settings generate."""

from __future__ import annotations

from services.runtime.config_cli import REFERENCE
from services.runtime.service import SERVICE_NAMES, load_adapter
from services.runtime.settings_doc import reference_markdown, setting_docs


def test_the_committed_parameter_reference_is_not_stale() -> None:
    committed = REFERENCE.read_text(encoding="utf-8")
    assert committed == reference_markdown(SERVICE_NAMES), f"{REFERENCE} is stale: run `make parameters`"


def test_the_reference_has_a_section_and_a_row_per_setting() -> None:
    text = reference_markdown(SERVICE_NAMES)
    for service in SERVICE_NAMES:
        assert f"\n## {service}\n" in text
        for doc in setting_docs(load_adapter(service).Settings, service):
            assert f"| `{doc.name}` |" in text
