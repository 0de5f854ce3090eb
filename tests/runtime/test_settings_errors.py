"""A service whose settings are wrong exits 2 at once, before the bus, with one line per problem naming the
setting and its environment variable (real processes: `python -m services.cli service NAME ...`)."""

from __future__ import annotations

import os
import subprocess
import time
from pathlib import Path

import pytest
import yaml

from tests.support import PAPER_MAP, REPO, child_env, intercept_argv

#: A bus endpoint nothing listens on: a service that got past its settings would wait for it (10 s).
NOWHERE = "tcp/127.0.0.1:9"


def run_service(
    tmp_path: Path, service: str, config: dict | str | None = None, env: dict[str, str] | None = None
) -> tuple[int, list[str], float]:
    """(exit code, stderr lines, seconds) of `intercept service SERVICE --id t [--config FILE]`; `config` is
    written as YAML (a dict) or as is (a str)."""
    argv = intercept_argv("service", service, "--id", "t")
    if config is not None:
        path = tmp_path / f"{service}.yaml"
        path.write_text(config if isinstance(config, str) else yaml.safe_dump(config), encoding="utf-8")
        argv += ["--config", str(path)]
    base = {k: v for k, v in child_env(NOWHERE).items() if not k.startswith(f"INTERCEPT_{service.upper()}_")}
    started = time.monotonic()
    proc = subprocess.run(argv, cwd=REPO, env={**base, **(env or {})}, capture_output=True, timeout=30)
    return proc.returncode, proc.stderr.decode().splitlines(), time.monotonic() - started


@pytest.mark.parametrize(
    ("service", "config", "env", "line"),
    [
        ("console", {"prot": 8080}, None, "console t: unknown setting prot (did you mean port?)"),
        (
            "console",
            {"port": 70000},
            None,
            "console t: setting port = 70000: Input should be less than or equal to 65535 "
            "(the config file or INTERCEPT_CONSOLE_PORT)",
        ),
        (
            "detector",
            {"train_s": "long"},
            None,
            "detector t: setting train_s = 'long': Input should be a valid number, unable to parse string as a "
            "number (the config file or INTERCEPT_DETECTOR_TRAIN_S)",
        ),
        (
            "camera",
            None,
            {"INTERCEPT_CAMERA_JPEG_QUALITY": "5"},
            "camera t: setting jpeg_quality = '5': Input should be greater than or equal to 10 "
            "(the config file or INTERCEPT_CAMERA_JPEG_QUALITY)",
        ),
        (
            "detector",
            None,
            {"INTERCEPT_DETECTOR_ZONES": "[{"},
            "detector t: setting zones: INTERCEPT_DETECTOR_ZONES is not valid JSON for it",
        ),
        (
            "localizer",
            {"map_file": PAPER_MAP, "model": "p3dx", "overrides": {"n_particles": 5}},
            None,
            "localizer t: setting overrides.n_particles = 5: Input should be greater than or equal to 10 "
            "(the config file or INTERCEPT_LOCALIZER_OVERRIDES__N_PARTICLES)",
        ),
        (
            "localizer",
            {"map_file": PAPER_MAP, "model": "p3dx", "overrides": {"sonar_sett": "all"}},
            None,
            "localizer t: unknown setting overrides.sonar_sett (did you mean overrides.sonar_set?)",
        ),
    ],
)
def test_a_wrong_setting_exits_2_with_one_line_naming_it(
    tmp_path: Path, service: str, config: dict | None, env: dict | None, line: str
) -> None:
    code, lines, _ = run_service(tmp_path, service, config, env)
    assert code == 2
    assert lines == [line]


def test_every_wrong_setting_gets_its_own_line(tmp_path: Path) -> None:
    code, lines, _ = run_service(
        tmp_path, "detector", {"train_s": -1, "zones": [{"name": "door", "polygon": [[0, 0]]}], "kk": 4}
    )
    assert code == 2
    assert len(lines) == 3, lines
    assert lines[0].startswith("detector t: setting train_s = -1: Input should be greater than 0")
    assert lines[1].startswith("detector t: setting zones.0.polygon = [[0, 0]]: List should have at least 3")
    assert lines[2] == "detector t: unknown setting kk (did you mean k?)"


@pytest.mark.parametrize(
    ("text", "problem"),
    [
        ("port: [8080\nhost: x\n", "YAML syntax error at line 2, column 5"),
        ("- port\n- host\n", "must be a YAML mapping (setting: value), not a list"),
    ],
)
def test_a_config_file_that_is_not_a_yaml_mapping_is_one_line_naming_it(
    tmp_path: Path, text: str, problem: str
) -> None:
    code, lines, elapsed = run_service(tmp_path, "console", text)
    assert code == 2
    assert len(lines) == 1 and lines[0].startswith(f"console t: {tmp_path / 'console.yaml'}: {problem}"), (
        lines
    )
    assert elapsed < 2.0


def test_a_missing_config_file_is_one_line_naming_it(tmp_path: Path) -> None:
    missing = tmp_path / "nope.yaml"
    proc = subprocess.run(
        intercept_argv("service", "console", "--id", "t", "--config", str(missing)),
        cwd=REPO,
        env={**os.environ, **child_env(NOWHERE)},
        capture_output=True,
        timeout=30,
    )
    assert proc.returncode == 2
    assert proc.stderr.decode().splitlines() == [
        f"console t: {missing}: cannot read: No such file or directory"
    ]


REQUIRED_FILES = [  # (service, settings given, the required setting left out)
    ("localizer", {"model": "p3dx"}, "map_file"),
    ("localizer", {"map_file": PAPER_MAP}, "model"),
    ("navigator", {"model": "p3dx"}, "map_file"),
    ("navigator", {"map_file": PAPER_MAP}, "model"),
    ("bridge", {}, "model"),
    ("mapstore", {}, "robot_model"),
]


@pytest.mark.parametrize(("service", "given", "missing"), REQUIRED_FILES)
def test_a_service_started_without_a_file_it_needs_names_the_setting(
    tmp_path: Path, service: str, given: dict, missing: str
) -> None:
    code, lines, elapsed = run_service(tmp_path, service, given)
    env = f"INTERCEPT_{service.upper()}_{missing.upper()}"
    assert code == 2
    assert lines == [f"{service} t: setting {missing} is required (set it in the config file or {env})"]
    assert elapsed < 2.0


def test_a_localizer_started_with_no_settings_names_both_files() -> None:
    proc = subprocess.run(
        intercept_argv("service", "localizer", "--id", "r1"),
        cwd=REPO,
        env={k: v for k, v in child_env(NOWHERE).items() if not k.startswith("INTERCEPT_LOCALIZER_")},
        capture_output=True,
        timeout=30,
    )
    assert proc.returncode == 2
    assert proc.stderr.decode().splitlines() == [
        "localizer r1: setting map_file is required (set it in the config file or INTERCEPT_LOCALIZER_MAP_FILE)",
        "localizer r1: setting model is required (set it in the config file or INTERCEPT_LOCALIZER_MODEL)",
    ]


@pytest.mark.parametrize(
    ("service", "settings", "line"),
    [
        (
            "localizer",
            {"map_file": "{tmp}/site.map.yaml", "model": "p3dx"},
            "localizer t: setting map_file: cannot read {tmp}/site.map.yaml: No such file or directory "
            "(the config file or INTERCEPT_LOCALIZER_MAP_FILE)",
        ),
        (
            "navigator",
            {"map_file": "{tmp}", "model": "p3dx"},  # a directory: not a file it can read
            "navigator t: setting map_file: cannot read {tmp}: Is a directory "
            "(the config file or INTERCEPT_NAVIGATOR_MAP_FILE)",
        ),
        (
            "console",
            {"map_file": "{tmp}/site.map.yaml"},
            "console t: setting map_file: cannot read {tmp}/site.map.yaml: No such file or directory "
            "(the config file or INTERCEPT_CONSOLE_MAP_FILE)",
        ),
        (
            "bridge",
            {"model": "p9dx"},
            "bridge t: setting model: no robot parameter file for model 'p9dx' (known: p2dx, p3dx, p3dx-sh; "
            "or a path) (the config file or INTERCEPT_BRIDGE_MODEL)",
        ),
        (
            "mapstore",
            {"robot_model": "p3dx", "robot_models": {"r2": "{tmp}/r2.yaml"}},
            "mapstore t: setting robot_models: no robot parameter file for model '{tmp}/r2.yaml' (known: p2dx, "
            "p3dx, p3dx-sh; or a path) (the config file or INTERCEPT_MAPSTORE_ROBOT_MODELS)",
        ),
    ],
)
def test_a_file_a_setting_names_that_cannot_be_read_is_one_line_naming_setting_and_path(
    tmp_path: Path, service: str, settings: dict, line: str
) -> None:
    given = yaml.safe_load(yaml.safe_dump(settings).replace("{tmp}", str(tmp_path)))
    code, lines, elapsed = run_service(tmp_path, service, given)
    assert code == 2
    assert lines == [line.replace("{tmp}", str(tmp_path))]
    assert elapsed < 2.0
