"""The detector service as a real process on a real bus: frames and odometry in, detections, mask and
autonomous targets out; relearn on command; bad frames dropped without a crash."""

from __future__ import annotations

import time

import numpy as np

from schemas.messages import (
    CameraFrame,
    Detections,
    DetectorCommand,
    Event,
    EventKind,
    Health,
    Odometry,
    PixelFormat,
    Target,
)
from tests.support import wait_for

W, H = 160, 120


def _frame(rng: np.random.Generator, seq: int, stamp: int, robot_u: float | None, person_v: float | None):  # noqa: ANN202
    img = np.full((H, W, 3), 120, np.float32) + rng.normal(0, 1.5, (H, W, 3))
    if robot_u is not None:
        img[70:90, int(robot_u) : int(robot_u) + 20] = (30, 40, 200)
    if person_v is not None:
        img[int(person_v) : int(person_v) + 30, 10:22] = (160, 60, 60)
    pix = np.clip(img, 0, 255).astype(np.uint8)
    return CameraFrame(
        stamp_ns=stamp, cam_id="cam3", seq=seq, width=W, height=H, pixel_format=PixelFormat.BGR8,
        pixels=pix.tobytes(),
    )  # fmt: skip


def test_detector_service_marks_the_robot_raises_zone_targets_and_relearns(bus, start_service) -> None:
    dets: list[Detections] = []
    masks: list[CameraFrame] = []
    targets: list[Target] = []
    events: list[Event] = []
    health: list[Health] = []
    bus.subscribe(bus.keys.detections("cam3"), Detections, lambda m, _k: dets.append(m))
    bus.subscribe(bus.keys.mask("cam3"), CameraFrame, lambda m, _k: masks.append(m))
    bus.subscribe(bus.keys.target("cam3"), Target, lambda m, _k: targets.append(m))
    bus.subscribe(bus.keys.event(EventKind.INTRUDER_SEEN.value), Event, lambda m, _k: events.append(m))
    bus.subscribe(bus.keys.health("detector", "cam3"), Health, lambda m, _k: health.append(m))
    config = {
        "robots": ["r1"],
        "train_s": 1.0,
        "autonomous_targets": True,
        "zones": [{"name": "west", "polygon": [[0, 0], [40, 0], [40, 120], [0, 120]]}],
        "dwell_s": 1.0,
        "mask_rate_hz": 2.0,
        "predict": False,
    }
    start_service("detector", "cam3", config=config)
    frame_pub = bus.publisher(bus.keys.frame("cam3"), CameraFrame, kind="frame")
    odom_pub = bus.publisher(bus.keys.odom("r1"), Odometry)
    rng = np.random.default_rng(0)
    fps = 15.0
    t0 = time.time_ns()
    u = 60.0
    for i in range(int(6 * fps)):
        stamp = t0 + int(i * 1e9 / fps)
        present = i >= 20
        if present:
            u += 0.2 * 60 / fps  # 60 px per metre
            odom_pub.put(
                Odometry(stamp_ns=stamp, robot_id="r1", x_m=0, y_m=0, theta_rad=0, v_mps=0.2, omega_radps=0)
            )
        frame_pub.put(_frame(rng, i, stamp, u if present else None, 20 + i * 0.2 if present else None))
        if i == 30:
            bus.session.put(bus.keys.frame("cam3"), b"ICF1 not a frame")  # bad input must not crash it
        time.sleep(1 / fps)
    wait_for(lambda: dets and dets[-1].frame_seq >= int(6 * fps) - 5, 10, "detections of the last frames")
    last = dets[-1]
    assert last.model_state == "ready" and len(last.blobs) == 2
    assert last.robot is not None and last.robot.robot_id == "r1" and last.robot.confident
    robot_blob = next(b for b in last.blobs if b.track_id == last.robot.track_id)
    assert robot_blob.bbox[1] >= 65  # the robot's row band, not the person's
    assert masks and masks[-1].pixel_format is PixelFormat.JPEG
    wait_for(lambda: events, 5, "INTRUDER_SEEN event")
    assert targets and all(t.source.value == "detector" and t.track_id is not None for t in targets)
    assert events[0].track_id == targets[0].track_id
    wait_for(lambda: any(h.dropped >= 1 for h in health), 10, "the bad frame counted as dropped")
    # relearn: the next frames are training frames again
    bus.put(
        bus.keys.detector_command("cam3"),
        DetectorCommand(stamp_ns=time.time_ns(), cam_id="cam3", action="relearn"),
    )
    time.sleep(0.5)
    n_before = len(dets)
    for j in range(5):
        stamp = t0 + int((100 + j) * 1e9 / fps)
        frame_pub.put(_frame(rng, 100 + j, stamp, None, None))
        time.sleep(1 / fps)
    wait_for(lambda: len(dets) > n_before and dets[-1].frame_seq >= 103, 10, "detections after relearn")
    assert dets[-1].model_state == "learning"


def test_detector_service_uses_the_mapping_store_prediction_to_pick_between_still_blobs(
    bus, start_service
) -> None:
    from schemas.messages import LookupReply, LookupRequest, PoseEstimate
    from services.runtime.bus import decode, reply

    asked: list[LookupRequest] = []

    def on_query(query) -> None:  # noqa: ANN001 - a zenoh.Query
        with query:
            req = decode(LookupRequest, query.payload.to_bytes())
            asked.append(req)
            reply(
                query,
                LookupReply(
                    stamp_ns=req.stamp_ns, cam_id="cam4", direction=req.direction, query=req.point, known=True,
                    point=(121.0, 90.0), uncertainty=4.0, method="test",
                ),
            )  # fmt: skip

    bus.queryable_raw(bus.keys.lookup("cam4"), on_query)
    dets: list[Detections] = []
    bus.subscribe(bus.keys.detections("cam4"), Detections, lambda m, _k: dets.append(m))
    start_service("detector", "cam4", config={"robots": ["r1"], "train_s": 1.0, "predict_period_s": 0.2})
    frame_pub = bus.publisher(bus.keys.frame("cam4"), CameraFrame, kind="frame")
    rng = np.random.default_rng(3)
    fps = 15.0
    t0 = time.time_ns()
    for i in range(int(5 * fps)):
        stamp = t0 + int(i * 1e9 / fps)
        img = np.clip(np.full((H, W, 3), 120, np.float32) + rng.normal(0, 1.5, (H, W, 3)), 0, 255)
        if i >= 20:  # two still objects: motion cannot tell them apart
            img[70:90, 30:50] = (30, 40, 200)
            img[70:90, 110:130] = (30, 40, 200)
        pix = img.astype(np.uint8)
        frame_pub.put(
            CameraFrame(stamp_ns=stamp, cam_id="cam4", seq=i, width=W, height=H, pixel_format=PixelFormat.BGR8,
                        pixels=pix.tobytes())
        )  # fmt: skip
        bus.put(
            bus.keys.odom("r1"),
            Odometry(stamp_ns=stamp, robot_id="r1", x_m=1, y_m=2, theta_rad=0, v_mps=0, omega_radps=0),
        )
        if i % 3 == 0:
            bus.put(
                bus.keys.pose("r1"),
                PoseEstimate(stamp_ns=stamp, robot_id="r1", map_id="m", x_m=1.0, y_m=2.0, theta_rad=0.0,
                             covariance=(0.01, 0, 0, 0, 0.01, 0, 0, 0, 0.01), converged=True, confidence=0.9,
                             n_particles=100),
            )  # fmt: skip
        time.sleep(1 / fps)
    wait_for(lambda: dets and dets[-1].frame_seq >= int(5 * fps) - 5, 10, "detections of the last frames")
    assert asked and asked[-1].direction == "ground_to_pixel" and asked[-1].point == (1.0, 2.0)
    last = dets[-1]
    assert len(last.blobs) == 2 and last.robot is not None and last.robot.confident
    picked = next(b for b in last.blobs if b.track_id == last.robot.track_id)
    assert picked.bbox[0] >= 100  # the blob at the predicted pixel, not the other one
