"""`intercept config show` and `intercept config check`: every service's settings, every manifest's configs."""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

import pytest
import yaml

from services.runtime.config_cli import check_manifest, main
from services.runtime.service import SERVICE_NAMES, load_adapter
from services.runtime.settings_doc import setting_docs
from tests.support import PAPER_MAP, REPO, intercept_argv

UNIT_SUFFIXES = ("_s", "_m", "_ms", "_hz", "_px", "_rad", "_mps", "_radps", "_pxps", "_mb")


@pytest.mark.parametrize("service", SERVICE_NAMES)
def test_config_show_lists_every_setting_with_type_default_unit_and_description(
    service: str, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["show", service, "--json"]) == 0
    shown = json.loads(capsys.readouterr().out)
    settings = load_adapter(service).Settings
    top = {row["name"].split(".")[0].removesuffix("[]") for row in shown["settings"]}
    assert top == set(settings.model_fields)
    for row in shown["settings"]:
        assert row["type"] and row["description"], row
        last = row["name"].split(".")[-1]
        if last.endswith(UNIT_SUFFIXES):
            assert row["unit"], f"{service} {row['name']} has no unit"
    assert main(["show", service]) == 0
    text = capsys.readouterr().out
    assert all(row["name"] in text for row in shown["settings"])


def test_config_show_names_nested_settings_dotted_and_required_ones() -> None:
    proc = subprocess.run(
        intercept_argv("config", "show", "localizer"), cwd=REPO, capture_output=True, timeout=60
    )
    assert proc.returncode == 0, proc.stderr.decode()
    lines = proc.stdout.decode().splitlines()
    assert any(line.split()[:3] == ["map_file", "str", "required"] for line in lines)
    n_particles = next(line for line in lines if line.startswith("overrides.n_particles "))
    assert "the profile's (paper 1000, default 3000)" in n_particles
    assert ">= 10, <= 1000000" in n_particles
    table = next(line for line in lines if line.startswith("particles_period_s "))
    assert table.split()[1:4] == ["float", "0.5", "s"]


def test_every_setting_names_its_environment_variable() -> None:
    docs = {d.name: d for d in setting_docs(load_adapter("localizer").Settings, "localizer")}
    assert docs["map_file"].env == "INTERCEPT_LOCALIZER_MAP_FILE"
    assert docs["overrides.n_particles"].env == "INTERCEPT_LOCALIZER_OVERRIDES__N_PARTICLES"
    zones = {d.name: d for d in setting_docs(load_adapter("detector").Settings, "detector")}
    assert zones["zones"].env == "INTERCEPT_DETECTOR_ZONES" and zones["zones[].name"].env is None


def test_config_check_passes_the_shipped_manifests() -> None:
    problems, checked = check_manifest(REPO / "deploy" / "sim.yaml")
    assert problems == [] and checked == 7
    for host in sorted((REPO / "deploy" / "sites" / "example").glob("*.yaml")):
        if host.name == "site.yaml":  # the site file, not a manifest
            continue
        problems, _ = check_manifest(host, check_files=False)  # their files are on the site's hosts
        assert problems == [], problems


def _manifest(tmp_path: Path, processes: list[dict], name: str = "m.yaml") -> Path:
    path = tmp_path / name
    path.write_text(yaml.safe_dump({"name": "test", "processes": processes}), encoding="utf-8")
    return path


def _write(path: Path, text: str) -> Path:
    path.write_text(text, encoding="utf-8")
    return path


def test_config_check_names_each_wrong_setting_with_its_file_and_process(tmp_path: Path) -> None:
    config_file = _write(tmp_path / "console.yaml", "port: 70000\n")
    manifest = _manifest(
        tmp_path,
        [
            {"name": "router", "run": ["router"]},
            {
                "name": "loc",
                "service": "localizer",
                "id": "r1",
                "config": {"map_fil": PAPER_MAP, "model": "p3dx"},
            },
            {"name": "ui", "service": "console", "id": "main", "config_file": str(config_file)},
        ],
    )
    problems, checked = check_manifest(manifest)
    assert checked == 2
    assert problems == [
        f"{manifest}: process loc (localizer): setting map_file is required "
        "(set it in the config file or INTERCEPT_LOCALIZER_MAP_FILE)",
        f"{manifest}: process loc (localizer): unknown setting map_fil (did you mean map_file?)",
        f"{config_file}: process ui (console) of {manifest}: setting port = 70000: Input should be less than "
        "or equal to 65535 (the config file or INTERCEPT_CONSOLE_PORT)",
    ]


def test_config_check_names_a_missing_or_broken_config_file(tmp_path: Path) -> None:
    broken = _write(tmp_path / "detector.yaml", "train_s: [1\n")
    manifest = _manifest(
        tmp_path,
        [
            {"name": "det", "service": "detector", "id": "cam0", "config_file": str(broken)},
            {"name": "cam", "service": "camera", "id": "cam0", "config_file": str(tmp_path / "camera.yaml")},
        ],
    )
    problems, _ = check_manifest(manifest)
    assert problems == [
        f"{broken}: YAML syntax error at line 2, column 1: expected ',' or ']', but got '<stream end>' "
        f"(process det of {manifest})",
        f"{tmp_path / 'camera.yaml'}: cannot read: No such file or directory (process cam of {manifest})",
    ]


def test_config_check_names_an_unknown_service_and_a_map_that_is_not_there(tmp_path: Path) -> None:
    manifest = _manifest(
        tmp_path,
        [
            {"name": "cam", "service": "kamera", "id": "cam0"},
            {
                "name": "nav",
                "service": "navigator",
                "id": "r1",
                "config": {"map_file": "site.map.yaml", "model": "p3dx"},
            },
        ],
    )
    problems, _ = check_manifest(manifest)
    assert problems[0].startswith(
        f"{manifest}: process cam (kamera): unknown service 'kamera': give one of camera"
    )
    assert problems[1] == (
        f"{manifest}: process nav (navigator): setting map_file: cannot read site.map.yaml: No such file or "
        "directory (the config file or INTERCEPT_NAVIGATOR_MAP_FILE)"
    )
    assert check_manifest(manifest, check_files=False)[0] == problems[:1]


@pytest.mark.parametrize(
    ("text", "problem"),
    [
        ("name: x\nprocesses: [\n", "YAML syntax error at line 3, column 1"),
        ("- name: x\n", "must be a YAML mapping (setting: value), not a list"),
        ("name: x\nprocesses: []\n", "manifest field processes = []: List should have at least 1 item"),
        ("name: x\nprocess: []\n", "manifest field processes is required"),
    ],
)
def test_config_check_of_a_manifest_that_cannot_be_read_is_one_line_naming_it(
    tmp_path: Path, text: str, problem: str
) -> None:
    manifest = _write(tmp_path / "m.yaml", text)
    problems, checked = check_manifest(manifest)
    assert problems[0].startswith(f"{manifest}: {problem}"), problems
    assert checked == 0


def test_config_check_exits_2_with_lines_and_0_with_a_summary(tmp_path: Path) -> None:
    good = _manifest(
        tmp_path, [{"name": "det", "service": "detector", "id": "cam0", "config": {"robots": ["r1"]}}]
    )
    bad = _write(tmp_path / "bad.yaml", "name: [\n")
    missing = tmp_path / "missing.yaml"
    proc = subprocess.run(
        intercept_argv("config", "check", str(good), str(bad), str(missing)),
        cwd=REPO,
        capture_output=True,
        timeout=60,
    )
    assert proc.returncode == 2
    assert proc.stdout.decode().splitlines() == [f"{good}: ok (1 service config checked)"]
    errors = proc.stderr.decode().splitlines()
    assert len(errors) == 2 and "Traceback" not in proc.stderr.decode()
    assert errors[0].startswith(f"{bad}: YAML syntax error") and errors[1].startswith(
        f"{missing}: cannot read"
    )
    ok = subprocess.run(
        intercept_argv("config", "check", "deploy/sim.yaml"), cwd=REPO, capture_output=True, timeout=60
    )
    assert ok.returncode == 0 and ok.stdout.decode() == "deploy/sim.yaml: ok (7 service configs checked)\n"


def test_config_check_names_a_run_command_intercept_does_not_have(tmp_path: Path) -> None:
    manifest = _manifest(
        tmp_path,
        [
            {"name": "router", "run": ["routr", "--listen", "tcp/127.0.0.1:7447"]},
            {"name": "router2", "run": ["router", "--lisen", "tcp/127.0.0.1:7447"]},
            {"name": "sim", "run": ["sim", "--world", "paper"]},  # a part's own options are its to check
        ],
    )
    problems, checked = check_manifest(manifest)
    assert checked == 0 and len(problems) == 2, problems
    assert problems[0].startswith(
        f"{manifest}: process router: run: argument COMMAND: invalid choice: 'routr'"
    )
    assert problems[1].startswith(f"{manifest}: process router2: run: unrecognized arguments: --lisen")
