"""A service whose settings are wrong exits 2 at once, before the bus, with one line per problem naming the
setting and its environment variable (real processes: `python -m services.cli service NAME ...`)."""

from __future__ import annotations

import os
import subprocess
import time
from pathlib import Path

import pytest
import yaml

from tests.support import REPO, child_env, intercept_argv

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
            {"overrides": {"n_particles": 5}},
            None,
            "localizer t: setting overrides.n_particles = 5: Input should be greater than or equal to 10 "
            "(the config file or INTERCEPT_LOCALIZER_OVERRIDES__N_PARTICLES)",
        ),
        (
            "localizer",
            {"overrides": {"sonar_sett": "all"}},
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
