"""Every service, for every key it subscribes to: malformed payloads (random bytes, another schema, NaN/inf,
10 MB, empty) are dropped and counted, and the service keeps serving (its health keeps coming, no errors)."""

from __future__ import annotations

import random
import re
import time

import pytest
import zenoh

from schemas.messages import Event, Health, Message, Odometry
from services.runtime import Bus
from tests.runtime.examples import example_messages
from tests.runtime.test_contract import natural_key
from tests.support import PAPER_MAP, wait_for


def _configs(tmp_path) -> dict[str, dict]:
    """A configuration that runs, per service (no hardware: the bridge points at a port nothing serves)."""
    return {
        "bridge": {"port": "socket://127.0.0.1:9", "model": "p3dx"},
        "console": {"port": 0, "map_file": PAPER_MAP},
        "detector": {"robots": ["r1"]},
        "localizer": {"map_file": PAPER_MAP, "model": "p3dx"},
        "mapstore": {"db_path": str(tmp_path / "samples.db"), "robot_model": "p3dx"},
        "navigator": {"map_file": PAPER_MAP, "model": "p3dx"},
    }


def _concrete(key_expr: str) -> str:
    return "/".join("fuzz" if part in ("*", "**", "$*") else part for part in key_expr.split("/"))


def _example_for(bus: Bus, key: str):
    """The example message whose key has the same shape as `key` (same family), if any."""
    shape = re.sub(r"/fuzz(?=/|$)", "/*", key)
    for msg in example_messages():
        k = natural_key(bus.keys, msg)
        parts, want = k.split("/"), shape.split("/")
        if len(parts) == len(want) and all(w in ("*", p) for w, p in zip(want, parts, strict=True)):
            return msg
    return None


def _bad_payloads(bus: Bus, key: str, rng: random.Random) -> list[bytes]:
    example = _example_for(bus, key)
    other: Message = Event(
        stamp_ns=1, kind="goal_accepted", service="fuzz", instance_id="fuzz", text="not yours"
    )
    if isinstance(example, Event):
        other = Odometry(stamp_ns=1, robot_id="fuzz", x_m=0, y_m=0, theta_rad=0, v_mps=0, omega_radps=0)
    bad = [
        bytes(rng.getrandbits(8) for _ in range(300)),
        other.encode(),
        b"",
        b"{" + b" " * (10 << 20) + b"}",
    ]
    if example is not None:
        payload = example.encode()
        for token in (b"NaN", b"Infinity"):
            mutated = re.sub(rb":-?\d+\.\d+", b":" + token, payload, count=1)
            if mutated != payload:
                bad.append(mutated)
    return bad


def _health(bus: Bus, service: str, instance: str, timeout_s: float = 8.0) -> Health:
    got: list[Health] = []
    sub = bus.subscribe(bus.keys.health(service, instance), Health, lambda h, _k: got.append(h))
    try:
        wait_for(lambda: got, timeout_s, f"health from {service}/{instance}")
    finally:
        sub.undeclare()
    return got[-1]


# Not here: the camera subscribes to nothing (it reads a capture device), and the recorder stores raw bytes,
# whatever they are, without acting on them (tests/recorder).
@pytest.mark.parametrize("service", ["bridge", "console", "detector", "localizer", "mapstore", "navigator"])
def test_service_drops_and_counts_malformed_input_on_every_key_and_keeps_serving(
    service, bus, start_service, tmp_path
):
    start_service(service, "fuzz", config=_configs(tmp_path)[service])
    before = _health(bus, service, "fuzz")
    assert before.inputs, f"{service} reports no inputs in its health"
    rng = random.Random(11)
    sent = 0
    queryables = []
    for key_expr in before.inputs:
        key = _concrete(key_expr)
        if key.split("/")[-1] == "lookup":
            queryables.append(key)
            continue
        for payload in _bad_payloads(bus, key, rng):
            bus.session.put(key, payload, congestion_control=zenoh.CongestionControl.BLOCK)
            sent += 1
            time.sleep(0.01)
    for key in queryables:
        replies = list(bus.session.get(key, payload=b"\x00garbage", timeout=3.0))
        assert replies and all(r.err is not None for r in replies), f"{service} answered garbage on {key}"
        sent += 1

    def counted() -> Health | None:
        h = _health(bus, service, "fuzz")
        return h if h.dropped - before.dropped >= sent else None

    after = wait_for(counted, 20.0, f"{service} to count all {sent} malformed payloads", interval_s=0.3)
    assert after.errors == before.errors, f"{service} raised errors on bad input: {after}"
    assert bus.alive(bus.keys.alive(service, "fuzz")), f"{service} died"
    time.sleep(2.5)
    assert _health(bus, service, "fuzz").stamp_ns > after.stamp_ns, f"{service} stopped reporting"
