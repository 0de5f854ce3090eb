"""The `intercept` command line: one sub-command per job, each with `--help`.

A user error (services/runtime/errors.py: a missing or unreadable file, an unknown name, a bad value, no
router, a port in use) is one line per problem on stderr and exit status 2, before anything starts; with
`--debug` (or INTERCEPT_DEBUG=1) it raises with its traceback. Anything else is a bug and keeps its traceback.
"""

from __future__ import annotations

import argparse
import contextlib
import importlib
import json
import os
import sys
import time
import uuid
from pathlib import Path
from typing import Any

from services.runtime.errors import (
    USER_ERROR_EXIT,
    CommandParser,
    UserError,
    non_negative_float,
    non_negative_int,
    user_error_lines,
)

#: `intercept bench <part>` and `intercept eval <part>`: the module whose `main(argv) -> int` runs it.
BENCHES = {
    "bus": "services.runtime.bench",
    "sim": "sim.bench.simulator",
    "bridge": "services.bridge.bench",
    "detector": "services.detector.bench",
    "localizer": "services.localizer.bench",
    "mapstore": "sim.bench.mapstore",
    "recorder": "services.recorder.bench",
    "console": "services.console.bench",
    "soak": "sim.bench.soak",
}
EVALS = {
    "detector": "sim.evaluation.detector",
    "localizer": "sim.evaluation.localizer",
    "mapstore": "sim.evaluation.mapstore",
    "navigator": "sim.evaluation.navigator",
    "mission": "sim.evaluation.mission",
}

#: What the optional extras of pyproject.toml install: top-level module -> the extra. The base install runs the
#: bridge, camera, detector, localizer, mapping store, navigator, router and the rest of this CLI.
EXTRA_OF_MODULE = {
    "starlette": "console",
    "uvicorn": "console",
    "mcap": "recorder",
    "zstandard": "recorder",
    "lz4": "recorder",
    "cryptography": "certs",
}


def missing_extra(exc: ModuleNotFoundError) -> str | None:
    """The extra that installs the module `exc` could not find, or None when it is no optional dependency."""
    return EXTRA_OF_MODULE.get((exc.name or "").partition(".")[0])


def _global_parser() -> argparse.ArgumentParser:
    """The options before the command word, for every command (those whose parts parse their own too)."""
    p = CommandParser(prog="intercept", add_help=False)
    p.add_argument("--log-level", default="INFO", help="logging level (default INFO)")
    p.add_argument(
        "--insecure",
        action="store_true",
        help="allow plain TCP (no TLS, no access control) off loopback; sets INTERCEPT_INSECURE=1",
    )
    p.add_argument(
        "--debug",
        action="store_true",
        help="a user error (bad file, name or value; no router) raises with its traceback instead of one "
        "line (also INTERCEPT_DEBUG=1)",
    )
    return p


def _parser() -> argparse.ArgumentParser:
    p = CommandParser(
        prog="intercept",
        description="Drive a robot to any pixel of an uncalibrated camera. See README.md.",
        parents=[_global_parser()],
    )
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")

    up = sub.add_parser("up", help="start a deployment manifest (default deploy/sim.yaml)")
    up.add_argument("manifest", nargs="?", default="deploy/sim.yaml")

    st = sub.add_parser("status", help="list live service instances and their health")
    st.add_argument("--wait", type=non_negative_float, default=2.5, help="seconds to collect health reports")
    st.add_argument("--json", action="store_true", help="print one JSON object")

    rt = sub.add_parser("router", help="run a zenoh router (config deploy/zenoh/router.json5)")
    rt.add_argument("--config", type=Path, default=None, help="router JSON5 config")
    rt.add_argument("--listen", action="append", help="listen endpoint (repeatable), e.g. tcp/127.0.0.1:7447")

    sv = sub.add_parser("service", help="run one service instance")
    sv.add_argument(
        "name", help="camera, detector, localizer, mapstore, navigator, bridge, console, recorder"
    )
    sv.add_argument("--id", required=True, help="instance id (camera id, robot id, ...)")
    sv.add_argument("--config", type=Path, default=None, help="settings YAML file")
    sv.add_argument(
        "--settings-digest",
        action="store_true",
        help="print the digest of the settings this instance would run with, and exit",
    )

    sm = sub.add_parser("sim", help="run the simulator (robots over ARCOS/TCP, cameras over MJPEG/HTTP)")
    sm.add_argument("args", nargs=argparse.REMAINDER, help="simulator options (see `intercept sim --help`)")

    sc = sub.add_parser("schemas", help="message schemas")
    sc_sub = sc.add_subparsers(dest="schemas_command", required=True, metavar="COMMAND")
    ex = sc_sub.add_parser("export", help="write one JSON Schema per message into DIR")
    ex.add_argument("dir", type=Path)

    tg = sub.add_parser("target", help="send a target (a pixel of a camera's image) to the navigators")
    tg.add_argument("--cam", required=True, help="camera id")
    tg.add_argument("--pixel", nargs=2, type=float, metavar=("U", "V"), required=True, help="column, row")
    tg.add_argument("--robot", default=None, help="a particular robot (default: any)")
    tg.add_argument("--source", default="cli", choices=["cli", "operator", "alarm"])
    tg.add_argument("--id", dest="target_id", default=None, help="target id (default: random)")
    tg.add_argument("--cancel", action="store_true", help="cancel this target id")

    es = sub.add_parser("estop", help="engage (or --clear) the e-stop of a robot or all robots")
    es.add_argument("--robot", default="*", help="robot id (default: all)")
    es.add_argument("--clear", action="store_true", help="release the e-stop")
    es.add_argument("--reason", default="", help="why")

    ev = sub.add_parser("events", help="print events as JSON lines (what an alarm system would receive)")
    ev.add_argument("--kind", default="*", help="event kind (default: all)")
    ev.add_argument(
        "--count", type=non_negative_int, default=0, help="stop after N events (default: run until Ctrl-C)"
    )
    ev.add_argument(
        "--timeout", type=non_negative_float, default=0.0, help="stop after this many seconds (0 = never)"
    )

    for name, table in (("bench", BENCHES), ("eval", EVALS)):
        b = sub.add_parser(name, help=f"{name} a part: {', '.join(table)} (or all); --json prints one object")
        b.add_argument("part", choices=[*table, "all"])
        b.add_argument("args", nargs=argparse.REMAINDER, help="the part's own options")

    dp = sub.add_parser(
        "deploy", help="deployment across hosts: certs, router configs (see deploy/README.md)"
    )
    dp.add_argument("args", nargs=argparse.REMAINDER, help="`intercept deploy --help`")

    cf = sub.add_parser("config", help="services' settings: show, check a manifest's, write the reference")
    cf.add_argument("args", nargs=argparse.REMAINDER, help="`intercept config --help`")

    for name in ("record", "replay"):
        r = sub.add_parser(name, help=f"{name} bus traffic (MCAP)")
        r.add_argument("args", nargs=argparse.REMAINDER)
    return p


def run_cli(argv: list[str]) -> int:
    """Parse `argv` and run the chosen sub-command. A user error (see `user_error_lines`; a command that
    needs an extra that is not installed says which) is one line per problem on stderr, each starting with
    the command, and returns 2; with `--debug` or INTERCEPT_DEBUG=1 it raises. Any other exception raises."""
    try:
        return _run(argv)
    except Exception as exc:
        lines = _user_error(exc)
        if lines is None or _debug(argv):
            raise
        for line in lines:
            print(f"{_command_prefix(argv)}: {line}", file=sys.stderr, flush=True)
        return USER_ERROR_EXIT


def _user_error(exc: Exception) -> list[str] | None:
    if isinstance(exc, ModuleNotFoundError):
        extra = missing_extra(exc)
        if extra is None:
            return None
        return [f"needs the {extra!r} extra ({exc.name} is not installed): pip install 'intercept[{extra}]'"]
    return user_error_lines(exc)


def _debug(argv: list[str]) -> bool:
    """Whether user errors keep their traceback: `--debug` among the global options, or INTERCEPT_DEBUG."""
    return "--debug" in _global_options(argv) or os.environ.get("INTERCEPT_DEBUG", "") not in ("", "0")


def _global_options(argv: list[str]) -> list[str]:
    """The options before the command word."""
    options, rest = [], list(argv)
    while rest and rest[0].startswith("-"):
        take = 2 if rest[0] == "--log-level" else 1
        options += rest[:take]
        rest = rest[take:]
    return options


def _command_words(argv: list[str]) -> str:
    """The command `argv` names, for messages: `service console`, `record`, `deploy certs`."""
    rest = list(argv[len(_global_options(argv)) :])
    two_words = ("service", "bench", "eval", "deploy", "config", "schemas")
    if len(rest) >= 2 and rest[0] in two_words and not rest[1].startswith("-"):
        return " ".join(rest[:2])
    return " ".join(rest[:1])


def _command_prefix(argv: list[str]) -> str:
    """`intercept` and the command `argv` names, when it is one: what each error line starts with."""
    words = _command_words(argv)
    return f"intercept {words}" if words and words.split()[0] in _COMMANDS else "intercept"


def _run(argv: list[str]) -> int:
    options = _global_options(argv)
    direct = _direct_part(argv[len(options) :])
    if direct is not None:  # the part parses its own options (and answers its own --help)
        _apply_global(_global_parser().parse_args(options))
        return _call_part(*direct)
    args = _parser().parse_args(argv)
    _apply_global(args)
    return _COMMANDS[args.command](args)


def _apply_global(args: argparse.Namespace) -> None:
    from services.runtime.service import configure_logging

    configure_logging(args.log_level)
    if args.insecure:
        os.environ["INTERCEPT_INSECURE"] = "1"  # children (launcher, services) inherit it


def run_problem(argv: list[str]) -> str | None:
    """What is wrong with `intercept ARGV` as a manifest's `run:` would start it (an unknown command, an
    option it does not take), or None. The options of commands that parse their own (`sim`, `bench PART`,
    ...) are theirs to check when they start."""
    if _direct_part(argv) is not None:
        return None
    try:
        _parser().parse_args(argv)
    except UserError as exc:
        return exc.lines[0]
    except SystemExit:  # --help
        return None
    return None


def _message(model: type, options: dict[str, str], **fields: Any) -> Any:
    """`model(**fields)`, a message built from command-line options; raises UserError naming the option
    (`options`: field -> option) whose value the model refuses."""
    from pydantic import ValidationError

    try:
        return model(**fields)
    except ValidationError as exc:
        lines: dict[str, str] = {}
        for error in exc.errors():  # the first error of each field: a union's members each add one
            field = str(error["loc"][0]) if error["loc"] else ""
            value = fields.get(field)
            shown = " ".join(map(str, value)) if isinstance(value, tuple | list) else repr(value)
            lines.setdefault(field, f"{options.get(field, field)} {shown}: {error['msg']}")
        raise UserError(list(lines.values())) from None


def _up(args: argparse.Namespace) -> int:
    from services.runtime.launcher import run_manifest

    return run_manifest(args.manifest)


def _router(args: argparse.Namespace) -> int:
    from services.runtime.router import run_router

    return run_router(args.config, args.listen)


def _service(args: argparse.Namespace) -> int:
    from services.runtime.service import run_service

    return run_service(args.name, args.id, args.config, digest_only=args.settings_digest)


def _sim(args: argparse.Namespace) -> int:
    return _call_part(_PART_COMMANDS["sim"], args.args)


def _schemas(args: argparse.Namespace) -> int:
    from schemas.export import export

    for path in export(args.dir):
        print(path)
    return 0


def _status(args: argparse.Namespace) -> int:
    from services.runtime.status import collect_status, format_status

    report = collect_status(wait_s=args.wait)
    print(json.dumps(report) if args.json else format_status(report))
    return 0


def _target(args: argparse.Namespace) -> int:
    from schemas.messages import Target
    from services.runtime import Bus

    target = _message(
        Target,
        {"cam_id": "--cam", "pixel": "--pixel", "robot_id": "--robot", "target_id": "--id"},
        stamp_ns=time.time_ns(),
        target_id=args.target_id or uuid.uuid4().hex[:12],
        cam_id=args.cam,
        pixel=(args.pixel[0], args.pixel[1]),
        source=args.source,
        robot_id=args.robot,
        cancel=args.cancel,
    )
    with Bus() as bus:
        bus.put(bus.keys.target(args.cam), target, kind="command")
        time.sleep(0.2)  # let the session flush before it closes
        print(target.model_dump_json())
    return 0


def _estop(args: argparse.Namespace) -> int:
    from schemas.messages import EStop
    from services.runtime import Bus

    msg = _message(
        EStop,
        {"robot_id": "--robot", "reason": "--reason"},
        stamp_ns=time.time_ns(),
        robot_id=args.robot,
        engaged=not args.clear,
        source="cli",
        reason=args.reason,
    )
    with Bus() as bus:
        bus.put(bus.keys.estop(args.robot), msg, kind="command")
        time.sleep(0.2)
        print(msg.model_dump_json())
    return 0


def _events(args: argparse.Namespace) -> int:
    import threading

    from schemas.messages import Event, EventKind
    from services.runtime import Bus

    kinds = [k.value for k in EventKind]
    if args.kind != "*" and args.kind not in kinds:
        raise UserError(f"--kind {args.kind}: no such event kind: give one of {', '.join(kinds)} (or *)")
    done = threading.Event()
    seen = 0

    def on_event(event: Event, _key: str) -> None:
        nonlocal seen
        print(event.model_dump_json(), flush=True)
        seen += 1
        if args.count and seen >= args.count:
            done.set()

    with Bus() as bus:
        bus.subscribe(bus.keys.event(args.kind), Event, on_event)
        with contextlib.suppress(KeyboardInterrupt):
            done.wait(args.timeout if args.timeout > 0 else None)
    return 0


def _bench_or_eval(table: dict[str, str], args: argparse.Namespace) -> int:
    parts = list(table) if args.part == "all" else [args.part]
    code = 0
    for part in parts:
        code |= _call_part(table[part], args.args)
    return code


def _call_part(module_name: str, argv: list[str]) -> int:
    try:
        module = importlib.import_module(module_name)
    except ModuleNotFoundError as exc:
        if module_name.startswith(exc.name or "\0"):
            raise UserError(f"{module_name} is not built yet") from None
        raise
    return int(module.main(list(argv)) or 0)


def _record(args: argparse.Namespace) -> int:
    return _call_part(_PART_COMMANDS["record"], args.args)


def _replay(args: argparse.Namespace) -> int:
    return _call_part(_PART_COMMANDS["replay"], args.args)


def _deploy(args: argparse.Namespace) -> int:
    return _call_part(_PART_COMMANDS["deploy"], args.args)


def _config(args: argparse.Namespace) -> int:
    return _call_part(_PART_COMMANDS["config"], args.args)


_PART_COMMANDS = {
    "sim": "sim.cli",
    "record": "services.recorder.record",
    "replay": "services.recorder.replay",
    "deploy": "services.deploy.cli",
    "config": "services.runtime.config_cli",
}


def _direct_part(argv: list[str]) -> tuple[str, list[str]] | None:
    """(module, its argv) when the command hands its options to a part: `sim ...`, `bench PART ...`."""
    if argv and argv[0] in _PART_COMMANDS:
        return _PART_COMMANDS[argv[0]], argv[1:]
    if len(argv) >= 2 and argv[0] in ("bench", "eval") and argv[1] != "all":
        table = BENCHES if argv[0] == "bench" else EVALS
        if argv[1] in table:
            return table[argv[1]], argv[2:]
    return None


_COMMANDS = {
    "up": _up,
    "status": _status,
    "router": _router,
    "service": _service,
    "sim": _sim,
    "schemas": _schemas,
    "target": _target,
    "estop": _estop,
    "events": _events,
    "bench": lambda a: _bench_or_eval(BENCHES, a),
    "eval": lambda a: _bench_or_eval(EVALS, a),
    "record": _record,
    "replay": _replay,
    "deploy": _deploy,
    "config": _config,
}
