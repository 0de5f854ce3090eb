"""`intercept service recorder --id main [--config FILE]`: record the bus as a long-running service.

Drops (queue overflow, invalid payloads) are counted in the service's health with their reasons; the health
detail names the file being written.
"""

from __future__ import annotations

from pathlib import Path

from pydantic import Field

from services.recorder.record import DEFAULT_OUT_DIR, build_capture
from services.runtime import ServiceContext, ServiceSettings
from services.runtime.defaults import default_of

STATUS_PERIOD_S = 1.0


class Settings(ServiceSettings):
    """Recorder settings: what to record, where, and when to start a new file."""

    keys: list[str] = Field(
        default_factory=list, description="key expressions to record; empty: everything under the prefix"
    )
    out_dir: Path = Field(default=DEFAULT_OUT_DIR, description="where the MCAP files go")
    split_mb: float | None = Field(
        default=1024.0,
        gt=0,
        description="start a new file after this much on disk; null: never",
        json_schema_extra={"unit": "MB"},
    )
    split_s: float | None = Field(
        default=default_of(build_capture, "split_s"),
        gt=0,
        description="start a new file after this long; null: never",
        json_schema_extra={"unit": "s"},
    )
    deployment: str = Field(
        default=default_of(build_capture, "deployment"),
        description="first part of the file names, stored in the metadata",
    )
    attach: list[Path] = Field(
        default_factory=list,
        description="files stored in every part (prior map, robot parameter files)",
        json_schema_extra={"file": "path"},
    )
    views: bool = Field(
        default=default_of(build_capture, "views"), description="write the Foxglove image/pose channels too"
    )


def start(ctx: ServiceContext, settings: Settings) -> None:
    """Subscribe to the configured keys and write them to MCAP until the service stops."""
    key_exprs = list(settings.keys) or [ctx.keys.everything()]
    capture = build_capture(
        ctx.keys,
        key_exprs,
        settings.out_dir,
        deployment=settings.deployment,
        split_mb=settings.split_mb,
        split_s=settings.split_s,
        attach=[str(p) for p in settings.attach],
        views=settings.views,
        on_drop=lambda key, reason: ctx.call_soon(lambda: ctx.count_drop(key, reason)),
    )
    capture.start()
    subscribers = [ctx.bus.subscribe_raw(expr, capture.offer) for expr in key_exprs]

    def report() -> None:
        ctx.received = capture.received
        current = capture.recording.current_file()
        stats = capture.recording.stats
        ctx.set_status(
            "ok" if not capture.write_errors else "degraded",
            f"file {current} | {stats.messages} msgs {stats.payload_bytes / 1e6:.1f} MB | "
            f"queued {capture.queued_bytes() / 1e6:.1f} MB | dropped {sum(capture.dropped().values())}",
        )

    def stop() -> None:
        for sub in subscribers:
            sub.undeclare()
        files = capture.close()
        summary = capture.summary()
        ctx.log.info(
            "recorded %d messages into %d file(s); dropped %d %s",
            summary["recorded"],
            len(files),
            summary["dropped"],
            summary["dropped_by_reason"] or "",
        )

    ctx.every(STATUS_PERIOD_S, report)
    ctx.on_stop(stop)
    ctx.log.info("recording %s to %s/", ", ".join(key_exprs), settings.out_dir)
