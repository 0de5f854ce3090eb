"""Run one service instance: `intercept service NAME --id ID [--config FILE]`.

A service is the module `services.<name>.adapter` with a `Settings` model (a `ServiceSettings`) and
`start(ctx, settings)`, which declares the service's subscriptions, publishers and timers. The runtime then
runs the worker loop until SIGINT or SIGTERM and closes the session cleanly.
"""

from __future__ import annotations

import importlib
import logging
import signal
import sys
from pathlib import Path
from types import ModuleType
from typing import Any

from services.runtime.bus import Bus
from services.runtime.config import BusConfig
from services.runtime.context import ServiceContext
from services.runtime.errors import UserError
from services.runtime.settings_check import SettingsProblem, load_checked

SERVICE_NAMES = ("camera", "detector", "localizer", "mapstore", "navigator", "bridge", "console", "recorder")


def configure_logging(level: str = "INFO") -> None:
    """One line per record on stderr: time, level, logger, message."""
    logging.basicConfig(
        level=getattr(logging, level.upper(), logging.INFO),
        format="%(asctime)s %(levelname)s %(name)s: %(message)s",
        stream=sys.stderr,
    )


def load_adapter(name: str) -> ModuleType:
    """The adapter module of a service (`bridge`, ...) or any module path (`mypkg.my_adapter`); raises
    UserError for a name that is neither."""
    if "." in name:
        try:
            module = importlib.import_module(name)
        except ModuleNotFoundError as exc:
            if not name.startswith(exc.name or "\0"):
                raise
            raise UserError(f"no adapter module {name!r}: check the name (or its PYTHONPATH)") from None
        return _check_adapter(module, name)
    if name not in SERVICE_NAMES:
        raise UserError(f"unknown service {name!r}: give one of {', '.join(SERVICE_NAMES)}")
    try:
        module = importlib.import_module(f"services.{name}.adapter")
    except ModuleNotFoundError as exc:
        if exc.name in (f"services.{name}", f"services.{name}.adapter"):
            raise UserError(f"service {name!r} is not built yet (no services/{name}/adapter.py)") from None
        raise
    return _check_adapter(module, f"services/{name}/adapter.py")


def _check_adapter(module: ModuleType, where: str) -> ModuleType:
    for attr in ("Settings", "start"):
        if not hasattr(module, attr):
            raise UserError(f"{where} has no {attr}: it is not a service adapter")
    return module


def run_service(
    name: str,
    instance_id: str,
    config_path: str | Path | None = None,
    values: dict[str, Any] | None = None,
    bus_config: BusConfig | None = None,
    digest_only: bool = False,
) -> int:
    """Run a service instance in this process until SIGINT/SIGTERM; returns the exit code (2, after one line
    per problem on stderr, when its settings are not valid or name a file it cannot read). With
    `digest_only`, print the digest of the settings it would run with and return."""
    adapter = load_adapter(name)
    service = getattr(adapter, "SERVICE", name)
    try:
        settings = load_checked(adapter.Settings, service, config_path, values)
    except SettingsProblem as exc:  # before the bus: one line per problem, no traceback
        for line in exc.lines:
            print(f"{service} {instance_id}: {line}", file=sys.stderr, flush=True)
        return 2
    if digest_only:
        print(settings.digest())
        return 0
    bus = Bus(bus_config or BusConfig.from_env().with_identity(f"{service}-{instance_id}"))
    ctx = ServiceContext(service, instance_id, bus)

    def on_signal(signum: int, _frame: object) -> None:
        ctx.log.info("signal %s: stopping", signal.Signals(signum).name)
        ctx.stop()

    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)
    ctx.log.info(
        "starting (prefix %s, bus %s, settings %s)",
        bus.config.prefix,
        ",".join(bus.config.zenoh_connect),
        settings.digest(),
    )
    try:
        adapter.start(ctx, settings)
    except Exception:
        ctx.log.exception("start failed")
        ctx.stop()
        ctx.spin()
        return 1
    ctx.spin()
    ctx.log.info("stopped")
    return 0
