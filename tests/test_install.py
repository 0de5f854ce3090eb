"""What a host installs: the base install runs a camera host's and a robot computer's services and the CLI; the
console, the recorder and certificate making are extras (pyproject.toml), loaded only by the commands that use
them, and a command whose extra is missing says which to install, in one line."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest

from services.commands import EXTRA_OF_MODULE
from tests.support import REPO

OPTIONAL_MODULES = sorted(EXTRA_OF_MODULE)
HOST_SERVICES = ("bridge", "camera", "detector", "localizer", "mapstore", "navigator")
#: The simulator and what runs on it need no extra either (only the multi-host site issues certificates).
SIM_MODULES = (
    "sim.cli",
    "sim.evaluation.mission",
    "sim.evaluation.detector",
    "sim.evaluation.localizer",
    "sim.evaluation.mapstore",
    "sim.evaluation.navigator",
    "sim.bench.simulator",
    "sim.bench.mapstore",
    "sim.bench.soak",
)
_REPORT = "optional modules loaded: "


def _child(code: str, *argv: str, blocked: tuple[str, ...] = ()) -> subprocess.CompletedProcess[str]:
    """Run `code` in a fresh interpreter from the repo with `blocked` modules unimportable (as if their extra
    were not installed); its stderr's last line names the optional modules it loaded."""
    prelude = f"import sys\nfor _name in {list(blocked)!r}:\n    sys.modules[_name] = None\n"
    report = (
        "\nimport json\n"
        f"_loaded = sorted({{m.partition('.')[0] for m, v in sys.modules.items() if v}} & set({OPTIONAL_MODULES!r}))\n"
        f"print({_REPORT!r} + json.dumps(_loaded), file=sys.stderr)\n"
    )
    return subprocess.run(
        [sys.executable, "-c", prelude + code + report, *argv],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=120,
    )


def _loaded(out: subprocess.CompletedProcess[str]) -> list[str]:
    last = out.stderr.strip().splitlines()[-1]
    assert last.startswith(_REPORT), out.stderr[-2000:]
    return json.loads(last.removeprefix(_REPORT))


_RUN_CLI = (
    "from services.cli import main\n"
    "try:\n"
    "    code = main(sys.argv[1:])\n"
    "except SystemExit as exc:\n"
    "    code = exc.code\n"
)


@pytest.mark.parametrize(
    "argv",
    [
        ["service", "bridge", "--help"],
        ["status", "--help"],
        ["up", "--help"],
        ["router", "--help"],
        ["deploy", "--help"],
        ["deploy", "routers", "--help"],
        ["bench", "--help"],
        ["eval", "--help"],
        ["sim", "--help"],
    ],
    ids=" ".join,
)
def test_commands_that_need_no_extra_load_none_of_the_optional_modules(argv: list[str]) -> None:
    out = _child(_RUN_CLI, *argv)
    assert out.returncode == 0, out.stderr[-2000:]
    assert _loaded(out) == []


def test_the_host_services_and_the_simulator_load_none_of_the_optional_modules() -> None:
    code = (
        "import importlib\n"
        "from services.runtime.service import load_adapter\n"
        f"for _name in {list(HOST_SERVICES)!r}:\n"
        "    load_adapter(_name)\n"
        f"for _name in {list(SIM_MODULES)!r}:\n"
        "    importlib.import_module(_name)\n"
    )
    out = _child(code)
    assert out.returncode == 0, out.stderr[-2000:]
    assert _loaded(out) == []


@pytest.mark.parametrize(
    ("argv", "blocked", "extra"),
    [
        (["service", "console", "--id", "main"], ("uvicorn", "starlette"), "console"),
        (["--log-level", "WARNING", "service", "recorder", "--id", "main"], ("mcap",), "recorder"),
        (["record", "--duration", "1"], ("mcap",), "recorder"),
        (["replay", "--help"], ("mcap",), "recorder"),
        (
            ["deploy", "certs", "--out", "unused", "--ca-name", "x", "--identities", "camera-cam0"],
            ("cryptography",),
            "certs",
        ),
    ],
    ids=lambda v: " ".join(v) if isinstance(v, list) else None,
)
def test_a_command_whose_extra_is_missing_names_it_in_one_line_and_exits_2(
    argv: list[str], blocked: tuple[str, ...], extra: str
) -> None:
    out = _child(
        _RUN_CLI + "sys.stderr.flush()\nprint('exit', code, file=sys.stderr)\n", *argv, blocked=blocked
    )
    lines = out.stderr.strip().splitlines()
    assert "Traceback" not in out.stderr, out.stderr[-2000:]
    assert lines[-2] == "exit 2", out.stderr[-2000:]
    assert len(lines) == 3, out.stderr  # the message, the exit code, the report of loaded modules
    assert f"pip install 'intercept[{extra}]'" in lines[0] and lines[0].startswith("intercept "), lines[0]


# ---------------------------------------------------------------------------------------------- a fresh venv

_UNREACHABLE = (
    "(from versions: none)",
    "NewConnectionError",
    "Failed to establish a new connection",
    "Temporary failure in name resolution",
    "Network is unreachable",
    "ConnectTimeoutError",
    "Read timed out",
    "ProxyError",
)


def _copy_project(dest: Path) -> Path:
    """The files a wheel is built from, copied (the build writes its own files next to them, not in the repo)."""
    dest.mkdir()
    for name in ("pyproject.toml", "README.md"):
        shutil.copy2(REPO / name, dest / name)
    for name in ("schemas", "services", "sim"):
        shutil.copytree(REPO / name, dest / name, ignore=shutil.ignore_patterns("__pycache__"))
    return dest


def test_a_base_install_runs_a_hosts_services_without_the_extras(tmp_path: Path) -> None:
    """`pip install PROJECT` (no extras) into a new venv: pip fetches the base dependencies (its cache makes it
    about half a minute); skipped, saying so, when no package index answers."""
    src = _copy_project(tmp_path / "src")
    venv = tmp_path / "venv"
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV")}
    subprocess.run([sys.executable, "-m", "venv", str(venv)], check=True, timeout=120, env=env)
    py, intercept = str(venv / "bin" / "python"), str(venv / "bin" / "intercept")
    t0 = time.monotonic()
    pip = subprocess.run(
        [py, "-m", "pip", "install", "--quiet", "--timeout", "20", "--retries", "2", str(src)],
        capture_output=True, text=True, timeout=240, env=env, cwd=tmp_path,
    )  # fmt: skip
    said = pip.stdout + pip.stderr
    why = [line.strip() for line in said.splitlines() if any(s in line for s in _UNREACHABLE)]
    if pip.returncode != 0 and why:
        pytest.skip(f"BASE INSTALL NOT TESTED: no package index reachable: {why[-1][:300]}")
    assert pip.returncode == 0, said[-3000:]
    print(f"base install: {time.monotonic() - t0:.1f} s")

    def run(*argv: str) -> subprocess.CompletedProcess[str]:
        return subprocess.run(argv, capture_output=True, text=True, timeout=120, env=env, cwd=tmp_path)

    out = run(intercept, "service", "bridge", "--help")
    assert out.returncode == 0, out.stderr[-2000:]
    for module in ("starlette", "uvicorn", "mcap", "cryptography"):
        out = run(py, "-c", f"import {module}")
        assert out.returncode != 0 and "ModuleNotFoundError" in out.stderr, f"{module} is in the base install"
    code = (
        "import services\n"
        "from services.runtime.service import load_adapter\n"
        f"for name in {list(HOST_SERVICES)!r}:\n"
        "    load_adapter(name)\n"
        "import sim.cli, sim.evaluation.mission\n"
        "print(services.__file__)\n"
    )
    out = run(py, "-c", code)
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.strip().startswith(str(venv)), out.stdout  # the installed package, not the repo's
    out = run(intercept, "service", "console", "--id", "main")
    assert out.returncode == 2 and "Traceback" not in out.stderr, out.stderr[-2000:]
    assert out.stderr.strip().splitlines() == [
        "intercept service console: needs the 'console' extra (uvicorn is not installed): "
        "pip install 'intercept[console]'"
    ]
    out = run(intercept, "deploy", "routers", "--help")
    assert out.returncode == 0, out.stderr[-2000:]
