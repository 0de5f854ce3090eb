"""The mapping store as a real service on a real router: ingest, acknowledge, look up, coverage, kill -9."""

from __future__ import annotations

import threading
import time

import numpy as np

from schemas.messages import CorrespondenceSample, Coverage, Detections, Health, LookupReply, LookupRequest
from services.mapstore.storage import SampleStore
from sim import mapstore_synthetic as synthetic
from tests.support import Inbox, wait_for


def _publish(bus, msgs, pace_every: int = 200) -> None:
    pubs = {}
    for i, m in enumerate(msgs):
        key = bus.keys.detections(m.cam_id) if isinstance(m, Detections) else bus.keys.pose(m.robot_id)
        pub = pubs.get(key) or pubs.setdefault(key, bus.publisher(key, type(m), kind="command"))
        pub.put(m)
        if i % pace_every == 0:
            time.sleep(0.01)


def _wait_ready(bus) -> None:
    """The service's queryable is declared after its subscriptions: once it answers, it listens."""
    req = LookupRequest(stamp_ns=0, cam_id="cam0", direction="pixel_to_ground", point=(1.0, 1.0))
    wait_for(
        lambda: bus.get(bus.keys.lookup("cam0"), req, LookupReply, timeout_s=0.5), 30.0, "lookup queryable"
    )
    time.sleep(0.5)  # and the router has had time to pass the subscriptions on


def _config(tmp_path):
    return {
        "db_path": str(tmp_path / "samples.db"),
        "robot_model": "p3dx",
        "refit_period_s": 0.3,
        "coverage_period_s": 0.3,
    }


def test_service_acknowledges_stored_samples_answers_lookups_and_publishes_coverage(
    start_service, bus, tmp_path
):
    samples, coverage, health = Inbox(), Inbox(), Inbox()
    bus.subscribe(bus.keys.sample("*"), CorrespondenceSample, samples)
    bus.subscribe(bus.keys.coverage("*"), Coverage, coverage)
    bus.subscribe(bus.keys.health("mapstore", "main"), Health, health)
    cfg = _config(tmp_path)
    start_service("mapstore", "main", config=cfg)
    _wait_ready(bus)
    cam = synthetic.demo_camera()
    msgs, _ = synthetic.feed(cam, n=1200, seed=7)
    n_det = sum(isinstance(m, Detections) for m in msgs)
    unsure = msgs[1].model_copy(update={"robot": msgs[1].robot.model_copy(update={"confident": False})})
    _publish(bus, [*msgs, unsure])
    wait_for(lambda: len(samples.all()) >= n_det, 60.0, f"{n_det} acknowledged samples")
    got = samples.all()
    assert len({s.sample_id for s in got}) == len(got) == n_det
    store = SampleStore(cfg["db_path"])  # a second reader while the service writes (WAL)
    assert store.count("cam0") == n_det
    store.close()
    wait_for(lambda: any(c.samples == n_det and c.covered_frac > 0 for c in coverage.all()), 60.0, "coverage")

    # Floor pixels between the robot's sampled ones (not on them), with the truth they see.
    uv = np.array([s.pixel for s in got[::30]]) + [3.0, 2.0]
    truth = synthetic.pixel_to_floor(cam, uv)
    errs = []
    for (u, v), t in zip(uv, truth, strict=True):
        req = LookupRequest(
            stamp_ns=1, cam_id="cam0", direction="pixel_to_ground", point=(float(u), float(v))
        )
        replies = bus.get(bus.keys.lookup("cam0"), req, LookupReply, timeout_s=2.0)
        assert len(replies) == 1
        if replies[0].known:
            errs.append(np.hypot(*(np.array(replies[0].point) - t)))
    assert len(errs) > 0.8 * len(uv)
    assert np.median(errs) < 0.03
    req = LookupRequest(stamp_ns=1, cam_id="nocam", direction="ground_to_pixel", point=(1.0, 1.0))
    (reply,) = bus.get(bus.keys.lookup("nocam"), req, LookupReply, timeout_s=2.0)
    assert not reply.known and reply.point is None and reply.reason
    wait_for(
        lambda: any(h.drop_reasons.get("blob_not_confident", 0) >= 1 for h in health.all()),
        30.0,
        "the unconfident sighting counted in health",
    )


def test_service_killed_with_sigkill_keeps_every_acknowledged_sample(start_service, bus, tmp_path):
    samples = Inbox()
    bus.subscribe(bus.keys.sample("*"), CorrespondenceSample, samples)
    cfg = _config(tmp_path)
    sp = start_service("mapstore", "main", config=cfg)
    _wait_ready(bus)
    msgs, _ = synthetic.feed(synthetic.demo_camera(), n=3000, seed=8)
    feeder = threading.Thread(target=_publish, args=(bus, msgs, 20), daemon=True)
    feeder.start()
    wait_for(lambda: len(samples.all()) >= 300, 30.0, "300 acknowledged samples")
    sp.kill()  # SIGKILL, mid-stream
    time.sleep(0.3)  # let acknowledgements already on the wire arrive
    acked = {s.sample_id: s for s in samples.all()}
    feeder.join(timeout=60)
    store = SampleStore(cfg["db_path"])
    stored = {r.sample_id: r for r in store.rows(limit=10**6)}
    store.close()
    assert len(stored) >= len(acked) > 0
    for sid, s in acked.items():
        assert sid in stored
        assert (stored[sid].u, stored[sid].v) == s.pixel
    # Restarted on the same file, the service reloads all of them.
    again = Inbox()
    bus.subscribe(bus.keys.coverage("*"), Coverage, again)
    start_service("mapstore", "main", config=cfg)
    wait_for(lambda: any(c.samples == len(stored) for c in again.all()), 60.0, "reloaded coverage")
