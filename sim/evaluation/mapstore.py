"""`intercept eval mapstore`: the mapping store learning from the real detector and localizer on the simulator.

Lockstep, 100 ms ticks (the navigator evaluation's `LockstepRun`): the navigator core wanders (fed the TRUE
pose, so its driving is not what is measured); every tick each camera's frame is rendered and run through
the real detector core (fed the robot's odometry), and the robot's SIPs through the real localizer core; the
mapping store ingests the detector's Detections, the localizer's PoseEstimates and the odometry, with all
its gates. The
world's people walk through. `--wrong-frac` of the frames where the detector reports a confident robot get a
WRONG sighting instead (a person's blob when one is in view, else a random floor pixel), still confident.

Before the robot moves, the detector learns the empty scene for `--train-s` seconds (the robot is hidden
from the render meanwhile), as a deployment would when the camera is installed.

Figures (truth: the floor point every pixel sees, `CameraRenderer.floor_xyz`, bumps included):
- `click_err_m_median`, `click_err_m_p95`: default method, on a grid (every 4 px) of floor pixels the table
  answers; `buckets_*` and `fitted_*` beside; `coverage_frac`: answered share of the visible floor pixels
  (inside the map outline).
"""

from __future__ import annotations

import json
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from schemas.messages import Detections, RobotSighting
from services.mapstore.core import MapStore
from services.mapstore.storage import SampleStore
from services.runtime.errors import CommandParser, fraction, non_negative_float, positive_float
from sim.evaluation.stack import BridgePath, stamp_ns


def _wrong_sighting(det: Detections, rng: np.random.Generator, floor_uv: np.ndarray) -> Detections:
    """The same frame with its robot sighting moved to another blob (or a random floor pixel)."""
    s = det.robot
    others = [b for b in det.blobs if s is None or b.track_id != s.track_id]
    if others:
        b = others[int(rng.integers(len(others)))]
        contact, track = b.contact, b.track_id
    else:
        u, v = floor_uv[int(rng.integers(len(floor_uv)))]
        contact, track = (float(u), float(v)), 9999
    wrong = RobotSighting(
        track_id=track, robot_id=s.robot_id, contact=contact, confidence=s.confidence, confident=True
    )
    return det.model_copy(update={"robot": wrong})


def run(
    world: str = "paper",
    minutes: float = 5.0,
    seed: int = 0,
    wrong_frac: float = 0.10,
    train_s: float = 3.0,
    db_path: Path | None = None,
) -> dict:
    """Run the scenario; the figures as a dict."""
    import cv2

    from schemas.robot_model import robot_model
    from services.detector.background import W4Params
    from services.detector.core import DetectorConfig, DetectorCore
    from services.localizer.localizer import Localizer
    from services.localizer.particle_filter import profile_config
    from services.localizer.raycast import DEFAULT_CACHE_DIR
    from services.navigator.core import NavigatorConfig
    from sim.evaluation.navigator import DT_S, LockstepRun

    t_wall = time.perf_counter()
    run_ = LockstepRun(world, seed, replace(NavigatorConfig(), wander="explore"))
    sim, rid = run_.sim, run_.robot_id
    model = robot_model(sim.robot(rid).spec.model)
    loc = Localizer(
        run_.prior_map, model, profile_config("default"), rid, seed=seed, cache_dir=DEFAULT_CACHE_DIR
    )
    cams = [c.id for c in sim.world.cameras]
    w4 = W4Params(train_s=train_s)
    detectors = {c: DetectorCore(DetectorConfig(cam_id=c, robot_ids=(rid,), w4=w4)) for c in cams}
    rng = np.random.default_rng([seed, 77])
    tmp = None
    if db_path is None:
        tmp = tempfile.TemporaryDirectory(prefix="mapstore-eval-")
        db_path = Path(tmp.name) / "samples.db"
    ms = MapStore(SampleStore(db_path, synchronous="NORMAL"))
    outline = np.array(sim.world.outline, dtype=np.float32)
    floor_px: dict[str, np.ndarray] = {}
    for c in cams:
        fx = sim.renderer(c).floor_xyz
        vv, uu = np.nonzero(np.isfinite(fx[..., 0]))
        floor_px[c] = np.column_stack([uu, vv]).astype(float)

    stats = {"frames": 0, "confident": 0, "wrong": 0, "poses": 0, "poses_converged": 0}
    frame_seq = 0
    # 1. The empty scene: detectors learn the background, the robot is hidden and still.
    t = 0.0
    while t < train_s + 0.5:
        sim.step(DT_S)
        t = sim.t_s
        for c in cams:
            r = sim.renderer(c).render(t, [], sim.people())
            detectors[c].step(r.image_bgr, stamp_ns(t), frame_seq)
        frame_seq += 1
    # 2. Wander: navigator drives, detector and localizer feed the store.
    bridge = BridgePath(rid, model)
    bridge.skip_to_now(sim)
    n_ticks = int(round(minutes * 60 / DT_S))
    for _ in range(n_ticks):
        run_.tick()
        msgs: list = []
        for odom, sonar in bridge.messages(sim):
            loc.on_odometry(odom)
            msgs.append(odom)
            for d in detectors.values():
                d.on_odometry(odom)
            if sonar is None:
                continue
            est, _ = loc.on_sonar(sonar)
            if est is not None:
                msgs.append(est)
                stats["poses"] += 1
                stats["poses_converged"] += int(est.converged)
        stamp = stamp_ns(sim.t_s)
        for c in cams:
            r = sim.render(c)
            det = detectors[c].step(r.image_bgr, stamp, frame_seq).detections
            stats["frames"] += 1
            if det.robot is not None and det.robot.confident:
                stats["confident"] += 1
                if rng.random() < wrong_frac:
                    det = _wrong_sighting(det, rng, floor_px[c])
                    stats["wrong"] += 1
            msgs.append(det)
        frame_seq += 1
        ms.ingest(msgs)
        ms.refit_due()
    ms.flush()
    ms.refit_all()

    # 3. Ground-click error on floor pixels vs the truth.
    out: dict = {
        "part": "mapstore",
        "world": world,
        "wander_minutes": minutes,
        "seed": seed,
        "wrong_frac": wrong_frac,
        "inputs": "real detector core on rendered frames, real localizer core on simulated SIPs; navigator wander",
        "samples": ms.accepted,
        "rejected": dict(ms.rejections()),
        **stats,
    }
    per_cam = {}
    all_err: dict[str, list[np.ndarray]] = {"default": [], "buckets": [], "fitted": []}
    answered = visible = 0
    for c in cams:
        renderer = sim.renderer(c)
        fx = renderer.floor_xyz
        vs, us = np.mgrid[2 : renderer.height : 4, 2 : renderer.width : 4]
        uv = np.column_stack([us.ravel(), vs.ravel()]).astype(float)
        truth = fx[vs.ravel(), us.ravel(), :2]
        ok = np.isfinite(truth).all(axis=1)
        inside = np.array(
            [cv2.pointPolygonTest(outline, (float(x), float(y)), False) >= 0 for x, y in truth[ok]]
        )
        ok[np.flatnonzero(ok)[~inside]] = False
        uv, truth = uv[ok], truth[ok]
        table = ms.tables.get(c)
        cam_out: dict = {"visible_floor_px": int(len(uv))}
        visible += len(uv)
        if table is None:
            per_cam[c] = {**cam_out, "samples": 0}
            continue
        for method in ("default", "buckets", "fitted"):
            est, _ = table.pixel_to_ground_many(uv, method)
            err = np.hypot(*(est - truth).T)
            known = np.isfinite(err)
            all_err[method].append(err[known])
            cam_out[f"{method}_answered_frac"] = round(float(known.mean()), 4)
            if method == "default":
                answered += int(known.sum())
        cam_out.update(samples=table.samples, default_method=table.default_method, heldout=table.heldout)
        per_cam[c] = cam_out

    def fig(errs: list[np.ndarray], q: float) -> float | None:
        e = np.concatenate(errs) if errs else np.zeros(0)
        return round(float(np.percentile(e, q)), 4) if len(e) else None

    out["click_err_m_median"] = fig(all_err["default"], 50)
    out["click_err_m_p95"] = fig(all_err["default"], 95)
    for m in ("buckets", "fitted"):
        out[f"{m}_click_err_m_median"] = fig(all_err[m], 50)
        out[f"{m}_click_err_m_p95"] = fig(all_err[m], 95)
    out["coverage_frac"] = round(answered / max(1, visible), 4)
    out["cameras"] = per_cam
    out["wall_s"] = round(time.perf_counter() - t_wall, 1)
    ms.store.close()
    if tmp is not None:
        tmp.cleanup()
    return out


def main(argv: list[str]) -> int:
    """`intercept eval mapstore [--world W] [--wander-minutes M] [--wrong-frac F] [--seed S] [--json]`."""
    p = CommandParser(prog="intercept eval mapstore", description=__doc__.split("\n\n")[0])
    p.add_argument("--world", default="paper", help="simulator world (paper, office, hall)")
    p.add_argument("--wander-minutes", type=positive_float, default=5.0, help="sim-minutes of wander")
    p.add_argument(
        "--wrong-frac", type=fraction, default=0.10, help="share of confident sightings made wrong"
    )
    p.add_argument("--seed", type=int, default=0)
    p.add_argument(
        "--train-s", type=non_negative_float, default=3.0, help="empty-scene background learning, sim-seconds"
    )
    p.add_argument("--db", type=Path, default=None, help="keep the sample file here (default: a temp file)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    args = p.parse_args(argv)
    result = run(args.world, args.wander_minutes, args.seed, args.wrong_frac, args.train_s, args.db)
    print(json.dumps(result) if args.json else json.dumps(result, indent=2))
    return 0
