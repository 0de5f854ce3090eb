"""`intercept config ...`: the services' settings — show them, check a manifest's, write the reference.

intercept config show SERVICE [--json]        every setting: name, type, default, unit, range, description
intercept config check MANIFEST... [--no-files]   every service config of the manifests; exit 2 on a problem
intercept config reference OUT               the Markdown parameter reference (deploy/PARAMETERS.md)
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

from pydantic import ValidationError

from services.runtime.errors import CommandParser, UserError
from services.runtime.launcher import REPO_DIR, Manifest, ProcessSpec
from services.runtime.service import SERVICE_NAMES, load_adapter
from services.runtime.settings import SettingsFileError, read_yaml_mapping
from services.runtime.settings_check import SettingsProblem, environment, load_checked, validation_lines
from services.runtime.settings_doc import reference_markdown, show_json, show_text

REFERENCE = REPO_DIR / "deploy" / "PARAMETERS.md"


def _parser() -> argparse.ArgumentParser:
    p = CommandParser(prog="intercept config", description="The services' settings.")
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")
    sh = sub.add_parser(
        "show", help="print a service's settings: name, type, default, unit, range, description"
    )
    sh.add_argument("service", choices=SERVICE_NAMES)
    sh.add_argument("--json", action="store_true", help="one JSON object")
    ck = sub.add_parser(
        "check",
        help="check every service config (inline `config:` and `config_file:`) of manifests; exit 2 on a problem",
    )
    ck.add_argument("manifests", nargs="+", type=Path, metavar="MANIFEST")
    ck.add_argument(
        "--no-files",
        action="store_true",
        help="do not check that the files the settings name (maps, robot parameter files) can be read, e.g. "
        "for another host's manifest",
    )
    rf = sub.add_parser("reference", help="write the Markdown parameter reference of every service")
    rf.add_argument(
        "out", type=Path, help=f"the file to write (the committed one: {REFERENCE.relative_to(REPO_DIR)})"
    )
    return p


def main(argv: list[str]) -> int:
    """Run `intercept config ARGV`."""
    args = _parser().parse_args(argv)
    if args.command == "show":
        sys.stdout.write(show_json(args.service) + "\n" if args.json else show_text(args.service))
        return 0
    if args.command == "reference":
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(reference_markdown(SERVICE_NAMES), encoding="utf-8")
        print(args.out)
        return 0
    code = 0
    for manifest in args.manifests:
        problems, checked = check_manifest(manifest, check_files=not args.no_files)
        for line in problems:
            print(line, file=sys.stderr)
        if problems:
            code = 2
        else:
            print(f"{manifest}: ok ({checked} service config{'s' if checked != 1 else ''} checked)")
    return code


def check_manifest(path: Path, check_files: bool = True) -> tuple[list[str], int]:
    """(one line per problem of the manifest at `path`, of its `run:` commands and of its services' settings,
    the number of service configs checked). Relative paths (config_file, maps) are taken from the repository, the launcher's
    working directory; each service sees the environment it would get (this one plus the process's `env`)."""
    try:
        data = read_yaml_mapping(path)
    except SettingsFileError as exc:
        return [str(exc)], 0
    try:
        manifest = Manifest.model_validate(data)
    except ValidationError as exc:
        return [f"{path}: {line}" for line in validation_lines(exc, Manifest, None, "manifest field")], 0
    problems: list[str] = []
    checked = 0
    for spec in manifest.processes:
        if spec.run is not None:
            problems += _check_run(path, spec)
            continue
        checked += 1
        problems += _check_process(path, spec, check_files)
    return problems, checked


def _check_run(manifest: Path, spec: ProcessSpec) -> list[str]:
    from services.commands import run_problem

    problem = run_problem(list(spec.run or []))
    return [f"{manifest}: process {spec.name}: run: {problem}"] if problem else []


def _check_process(manifest: Path, spec: ProcessSpec, check_files: bool) -> list[str]:
    here = f"{manifest}: process {spec.name} ({spec.service})"
    try:
        adapter = load_adapter(spec.service or "")
    except UserError as exc:  # unknown service, or one not built
        return [f"{here}: {line}" for line in exc.lines]
    except ImportError as exc:
        return [f"{here}: cannot import the service: {exc}"]
    if spec.config is not None and spec.config_file:
        return [f"{here}: give `config` or `config_file`, not both (the launcher would use config_file only)"]
    config_file = None
    if spec.config_file:
        config_file = Path(spec.config_file)
        if not config_file.is_absolute():
            config_file = REPO_DIR / config_file
        here = f"{spec.config_file}: process {spec.name} ({spec.service}) of {manifest}"
    service = getattr(adapter, "SERVICE", spec.service)
    try:
        with environment({**os.environ, **spec.env}):
            load_checked(
                adapter.Settings,
                service,
                config_file,
                spec.config,
                check_files=check_files,
                base_dir=REPO_DIR,
            )
    except SettingsProblem as exc:
        if config_file is not None and exc.lines and exc.lines[0].startswith(str(config_file)):
            return [f"{exc.lines[0]} (process {spec.name} of {manifest})"]  # the file itself names it
        return [f"{here}: {line}" for line in exc.lines]
    return []
