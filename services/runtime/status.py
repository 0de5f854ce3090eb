"""`intercept status`: which service instances are alive (liveliness) and their latest health."""

from __future__ import annotations

import threading
import time

from schemas.messages import Health
from services.runtime.bus import Bus


def collect_status(wait_s: float = 2.5, bus: Bus | None = None) -> dict:
    """Live instances from liveliness tokens, joined with the health reports heard within `wait_s`."""
    own = bus is None
    bus = bus or Bus()
    try:
        healths: dict[tuple[str, str], Health] = {}
        lock = threading.Lock()

        def on_health(msg: Health, _key: str) -> None:
            with lock:
                healths[(msg.service, msg.instance_id)] = msg

        bus.subscribe(bus.keys.health("*", "*"), Health, on_health)
        alive = bus.alive(bus.keys.alive("*", "*"))
        time.sleep(wait_s)
        instances = []
        for key in alive:
            service, instance = bus.keys.parse(key)[1:3]
            with lock:
                health = healths.get((service, instance))
            instances.append(
                {
                    "service": service,
                    "id": instance,
                    "health": health.model_dump(mode="json") if health else None,
                }
            )
        return {"prefix": bus.keys.prefix, "instances": instances}
    finally:
        if own:
            bus.close()


def format_status(report: dict) -> str:
    """A table for people."""
    rows = [
        f"{'SERVICE':<12} {'ID':<10} {'STATUS':<9} {'RECV':>8} {'PUB':>8} {'DROP':>6} {'ERR':>5} {'INPUT AGE':>9}"
    ]
    for inst in report["instances"]:
        h = inst["health"]
        if h is None:
            rows.append(f"{inst['service']:<12} {inst['id']:<10} {'alive':<9} (no health report yet)")
            continue
        age = "-" if h["last_input_age_s"] is None else f"{h['last_input_age_s']:.1f}s"
        rows.append(
            f"{inst['service']:<12} {inst['id']:<10} {h['status']:<9} {h['received']:>8} {h['published']:>8} "
            f"{h['dropped']:>6} {h['errors']:>5} {age:>9}"
        )
    if not report["instances"]:
        rows.append("(no live service instances)")
    return "\n".join(rows)
