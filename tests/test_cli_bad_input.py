"""Bad input to every `intercept` sub-command, each run as a real process: exit status 2, exactly one line on
stderr naming the input, no traceback. `--debug` (or INTERCEPT_DEBUG=1) brings the traceback back; a bug
keeps its own."""

from __future__ import annotations

import os
import re
import signal
import socket
import subprocess
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import pytest
import yaml

from services import commands
from services.recorder.recording import Recording, RecordingOptions
from sim.world import WORLDS_DIR
from tests.recorder.helpers import KEYS
from tests.support import REPO, free_port_number, intercept_argv

RELAY = "tests.runtime.relay_adapter"
#: Every case's process gives up on the (absent) router after this long.
OPEN_TIMEOUT_S = "0.5"
#: A case still running after this long has not refused its input.
CASE_TIMEOUT_S = 60


@dataclass(frozen=True)
class Case:
    """One bad invocation: `intercept COMMAND ARGV...`, and what its one line must name."""

    command: str
    argv: tuple[str, ...]
    names: str


def _write(path: Path, text: str) -> Path:
    path.write_text(text, encoding="utf-8")
    return path


def _yaml(path: Path, data: object) -> Path:
    return _write(path, yaml.safe_dump(data, sort_keys=False))


def _manifest(path: Path, process: dict, name: str | None = "bad") -> Path:
    data = {"processes": [{"name": "p", **process}]}
    if name is not None:
        data = {"name": name, **data}
    return _yaml(path, data)


def _world(tmp: Path, name: str, change) -> Path:  # noqa: ANN001 - a function editing the world's data
    data = yaml.safe_load((WORLDS_DIR / "paper.yaml").read_text(encoding="utf-8"))
    data["prior_map"] = str(WORLDS_DIR / "paper.map.yaml")
    change(data)
    return _yaml(tmp / name, data)


def _recording(tmp: Path) -> Path:
    from schemas.messages import Odometry

    rec = Recording(RecordingOptions(out_dir=tmp / "rec"), KEYS)
    odom = Odometry(stamp_ns=1, robot_id="r1", x_m=0, y_m=0, theta_rad=0, v_mps=0, omega_radps=0)
    rec.write(KEYS.odom("r1"), odom.encode(), 1_700_000_000_000_000_000)
    [path] = rec.close()
    return path


def _cases(tmp: Path, no_router: str, taken: int) -> list[Case]:
    missing = str(tmp / "missing.yaml")
    malformed = str(_write(tmp / "malformed.yaml", "name: x\nprocesses: [\n"))
    a_file = str(_write(tmp / "a-file", "x"))
    relay_wrong_type = str(_yaml(tmp / "relay-wrong-type.yaml", {"in_robot": [1, 2]}))
    relay_unknown = str(_yaml(tmp / "relay-unknown.yaml", {"in_robto": "x"}))
    console_range = str(_yaml(tmp / "console-range.yaml", {"port": 70000}))
    up_config_file = _manifest(
        tmp / "up-config-file.yaml", {"service": RELAY, "id": "x", "config_file": relay_wrong_type}
    )
    up = {
        "no-name": _manifest(tmp / "up-no-name.yaml", {"run": ["router"]}, name=None),
        "wrong-type": _manifest(tmp / "up-wrong-type.yaml", {"run": ["router"], "restart": "sometimes"}),
        "unknown-service": _manifest(tmp / "up-unknown.yaml", {"service": "kamera", "id": "c0"}),
        "range": _manifest(
            tmp / "up-range.yaml", {"service": "console", "id": "m", "config": {"port": 70000}}
        ),
        "run": _manifest(tmp / "up-run.yaml", {"run": ["routr"]}),
    }
    robot_in_table = str(
        _world(tmp, "w-in-table.yaml", lambda d: d["robots"][0].update(start=[2.5, 3.6, 0.0]))
    )
    world_wrong_type = str(_world(tmp, "w-wrong-type.yaml", lambda d: d["robots"][0].update(port="eighty")))
    site_no_name = str(_yaml(tmp / "site.yaml", {"hosts": [{"name": "a", "address": "10.0.0.1"}]}))
    recording = str(_recording(tmp))
    not_mcap = str(_write(tmp / "not.mcap", "not an mcap file"))
    return [
        Case("up", (missing,), missing),
        Case("up", (malformed,), malformed),
        Case("up", (str(up["no-name"]),), "name is required"),
        Case("up", (str(up["wrong-type"]),), "processes.0.restart"),
        Case("up", (str(up["unknown-service"]),), "'kamera'"),
        Case("up", (str(up["range"]),), "setting port = 70000"),
        Case("up", (str(up_config_file),), f"{relay_wrong_type}: process p"),
        Case("up", (str(up["run"]),), "process p: run: argument COMMAND: invalid choice: 'routr'"),
        Case("status", (), no_router),
        Case("status", ("--wait", "-1"), "--wait"),
        Case("status", ("--wait", "soon"), "--wait"),
        Case("router", ("--config", missing), missing),
        Case("router", ("--config", malformed), malformed),
        Case("router", ("--listen", "bogus"), "bogus"),
        Case("router", ("--listen", f"tcp/127.0.0.1:{taken}"), f"127.0.0.1:{taken}"),
        Case("service", ("kamera", "--id", "c0"), "'kamera'"),
        Case("service", ("localizer",), "--id"),
        Case("service", (RELAY, "--id", "x", "--config", missing), missing),
        Case("service", (RELAY, "--id", "x", "--config", malformed), malformed),
        Case("service", (RELAY, "--id", "x", "--config", relay_wrong_type), "setting in_robot"),
        Case("service", (RELAY, "--id", "x", "--config", relay_unknown), "in_robto"),
        Case("service", ("console", "--id", "m", "--config", console_range), "setting port = 70000"),
        Case("service", (RELAY, "--id", "x"), no_router),
        Case("sim", ("--world", "nosuch"), "'nosuch'"),
        Case("sim", ("--world", malformed), malformed),
        Case("sim", ("--world", robot_in_table), "robot r1: start (2.5, 3.6)"),
        Case("sim", ("--world", world_wrong_type), "robots.0.port"),
        Case("sim", ("--rate", "0"), "--rate"),
        Case("sim", ("--port-base", "70000"), "--port-base"),
        Case("sim", ("--no-cameras", "--port-base", str(taken)), f"127.0.0.1:{taken}"),
        Case("sim", ("--no-cameras", "--port-base", "0", "--connect", no_router), no_router),
        Case("schemas", ("export", a_file), a_file),
        Case("schemas", ("export", f"{a_file}/json"), f"{a_file}/json"),
        Case("schemas", (), "COMMAND"),
        Case("target", ("--cam", "cam0", "--pixel", "320", "240"), no_router),
        Case("target", ("--cam", "cam 0", "--pixel", "320", "240"), "--cam 'cam 0'"),
        Case("target", ("--cam", "cam0", "--pixel", "left", "240"), "--pixel"),
        Case("target", ("--cam", "cam0", "--pixel", "nan", "240"), "--pixel"),
        Case("estop", (), no_router),
        Case("estop", ("--robot", "r 1"), "--robot 'r 1'"),
        Case("events", (), no_router),
        Case("events", ("--kind", "nosuch"), "nosuch"),
        Case("events", ("--count", "-1"), "--count"),
        Case("bench", ("nosuch",), "'nosuch'"),
        Case("bench", ("bus", "--small", "0"), "--small"),
        Case("bench", ("sim", "--frames", "many"), "--frames"),
        Case("bench", ("bridge", "--model", "nosuch"), "'nosuch'"),
        Case("bench", ("soak", "--minutes", "0"), "--minutes"),
        Case("eval", ("nosuch",), "'nosuch'"),
        Case("eval", ("mission", "--world", "nosuch"), "'nosuch'"),
        Case("eval", ("mission", "--world", robot_in_table), "robot r1: start (2.5, 3.6)"),
        Case("eval", ("mission", "--seeds", "0"), "--seeds"),
        Case("eval", ("localizer", "--profile", "nosuch"), "'nosuch'"),
        Case("eval", ("localizer", "--set", "nonsense"), "--set"),
        Case("eval", ("mapstore", "--wrong-frac", "2"), "--wrong-frac"),
        Case("deploy", (), "COMMAND"),
        Case("deploy", ("routers", "--site", missing), missing),
        Case("deploy", ("routers", "--site", site_no_name), f"{site_no_name}: site field name is required"),
        Case("deploy", ("certs", "--out", str(tmp / "certs"), "--ca-name", "x", "--identities", "toaster-1"), "toaster-1"),
        Case("config", ("check", missing), missing),
        Case("config", ("check", str(up_config_file)), "setting in_robot"),
        Case("config", ("show", "kamera"), "'kamera'"),
        Case("config", ("reference", str(tmp)), str(tmp)),
        Case("record", (), no_router),
        Case("record", ("--attach", missing), missing),
        Case("record", ("--keys", "a/**/**"), "--keys"),
        Case("record", ("--split-mb", "0"), "--split-mb"),
        Case("replay", (missing,), missing),
        Case("replay", (not_mcap,), not_mcap),
        Case("replay", (recording, "--rate", "0"), "--rate"),
        Case("replay", (recording, "--remap", "cam0"), "'cam0'"),
        Case("replay", (recording,), no_router),
    ]  # fmt: skip


def listed_commands() -> set[str]:
    """The sub-commands `intercept --help` lists."""
    out = subprocess.run(intercept_argv("--help"), cwd=REPO, capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    listed = out.stdout.split("positional arguments:")[1].split("options:")[0]
    return set(re.findall(r"^ {4}(\w+)", listed, flags=re.M))


def _env(no_router: str, **extra: str) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if k != "INTERCEPT_DEBUG"}
    return {
        **env,
        "INTERCEPT_ZENOH_CONNECT": f'["{no_router}"]',
        "INTERCEPT_ZENOH_OPEN_TIMEOUT_S": OPEN_TIMEOUT_S,
        "PYTHONUNBUFFERED": "1",
        **extra,
    }


def _run(case: Case, env: dict[str, str], cwd: Path) -> str | None:
    """What is wrong with how `case` was refused, or None."""
    shown = f"intercept {case.command} {' '.join(case.argv)}"
    t0 = time.monotonic()
    proc = subprocess.Popen(
        intercept_argv(case.command, *case.argv),
        cwd=cwd,
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,
    )
    try:
        _out, stderr = proc.communicate(timeout=CASE_TIMEOUT_S)
    except subprocess.TimeoutExpired:  # e.g. a launcher restarting a service that cannot start
        os.killpg(proc.pid, signal.SIGKILL)
        proc.communicate()
        return f"{shown}: still running after {CASE_TIMEOUT_S} s"
    shown += f" ({time.monotonic() - t0:.1f} s)"
    lines = [line for line in stderr.splitlines() if line.strip()]
    if "Traceback" in stderr:
        return f"{shown}: a traceback:\n{stderr[-1500:]}"
    if proc.returncode != 2:
        return f"{shown}: exit status {proc.returncode}, not 2; stderr: {stderr[-500:]!r}"
    if len(lines) != 1:
        return f"{shown}: {len(lines)} lines on stderr, not 1: {lines}"
    if case.names not in lines[0]:
        return f"{shown}: the line does not name {case.names!r}: {lines[0]!r}"
    return None


def test_every_command_refuses_bad_input_with_status_2_and_one_line_naming_it(tmp_path: Path) -> None:
    no_router = f"tcp/127.0.0.1:{free_port_number()}"
    with socket.socket() as held:
        held.bind(("127.0.0.1", 0))
        held.listen(1)
        cases = _cases(tmp_path, no_router, held.getsockname()[1])
        assert {c.command for c in cases} == listed_commands(), "every sub-command has bad-input cases"
        cwd = tmp_path / "cwd"  # nothing a command writes lands in the repository
        cwd.mkdir()
        env = _env(no_router, PYTHONPATH=str(REPO))
        t0 = time.monotonic()
        with ThreadPoolExecutor(max_workers=6) as pool:
            problems = [p for p in pool.map(lambda c: _run(c, env, cwd), cases) if p]
        took = time.monotonic() - t0
    assert not problems, f"{len(problems)} of {len(cases)} cases:\n" + "\n".join(problems)
    assert took < 120, f"the sweep took {took:.0f} s"


@pytest.mark.parametrize("how", ["--debug", "INTERCEPT_DEBUG=1"])
@pytest.mark.parametrize("command", [["up"], ["sim", "--world"]])  # one the CLI parses, one a part parses
def test_debug_shows_the_traceback_of_a_user_error(tmp_path: Path, how: str, command: list[str]) -> None:
    missing = str(tmp_path / "missing.yaml")
    argv = [*command, missing]
    env = {**os.environ, "INTERCEPT_DEBUG": "1"} if how != "--debug" else dict(os.environ)
    if how == "--debug":
        argv = ["--debug", *argv]
    proc = subprocess.run(
        intercept_argv(*argv), cwd=REPO, env=env, capture_output=True, text=True, timeout=60
    )
    assert proc.returncode != 0 and "Traceback" in proc.stderr and "UserError" in proc.stderr
    assert missing in proc.stderr


def test_a_bug_keeps_its_traceback(monkeypatch: pytest.MonkeyPatch) -> None:
    def broken(_args: object) -> int:
        raise KeyError("a bug, not the user's input")

    monkeypatch.setitem(commands._COMMANDS, "status", broken)
    with pytest.raises(KeyError):
        commands.run_cli(["status"])


def test_a_user_error_is_one_line_starting_with_the_command(capsys: pytest.CaptureFixture[str]) -> None:
    assert commands.run_cli(["config", "show", "kamera"]) == 2
    [line] = capsys.readouterr().err.splitlines()
    assert line.startswith("intercept config show: argument service: invalid choice: 'kamera'")
    assert line.endswith("(see `intercept config show --help`)")
