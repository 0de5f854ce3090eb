"""Evaluate the detector on simulator frames with true masks: pixel F1, robot-vs-person pick, contact error.

Scenario (world `paper`, camera cam0): an empty-scene training period, then the robot drives a scripted
path (stops, turns on the spot, drives again) while the world's person walks through; odometry at 10 Hz.
The true contact pixel is the lowest point of the robot's TRUE mask along image-down (the same definition
the detector applies to its own mask); `contact_proj_err_px_median` also compares with the lowest projected
corner of the robot's footprint.

`long_run`: the same scenario for 80 s, five times, the person setting out 0, 8, ... 32 s later each time;
the pick figures over all five together. Counting: a frame with robot and person is *picked* when the
published sighting's blob holds most of the robot (>= half its pixels, >= 30 % of the blob), whatever its
confidence; `robot_confident_when_person_frac` counts only confident sightings (what the mapping store
uses), `wrong_confident_when_person_frac` confident sightings on anything else. Misses by kind: no sighting;
the robot's region merged with the person's; the robot standing still; another blob; plus right but
low-confidence frames (`right_low_confidence`, not a miss of the pick rate).

    python -m sim.evaluation.detector [--json] [--seconds 30] [--predict] [--no-long]
"""

from __future__ import annotations

import json
import math
import sys
from dataclasses import dataclass

import cv2
import numpy as np

from schemas.messages import Odometry
from schemas.robot_model import robot_model
from services.detector.background import W4Params
from services.detector.core import DetectorConfig, DetectorCore
from services.runtime.errors import CommandParser, positive_float
from sim.camera import CameraRenderer, RobotBody
from sim.people import person_position
from sim.world import load_world

# (duration s, v m/s, omega rad/s) legs of the robot's script, after it appears
LEGS = ((2.0, 0.0, 0.0), (6.0, 0.3, 0.0), (2.0, 0.0, 0.0), (2.0, 0.0, 0.5), (8.0, 0.3, 0.0), (10.0, 0.0, 0.0))


@dataclass
class _Robot:
    x: float
    y: float
    th: float

    def step(self, v: float, w: float, dt: float) -> None:
        self.x += v * math.cos(self.th) * dt
        self.y += v * math.sin(self.th) * dt
        self.th += w * dt


def _command(t_since: float) -> tuple[float, float]:
    for dur, v, w in LEGS:
        if t_since < dur:
            return v, w
        t_since -= dur
    return 0.0, 0.0


def _true_contact(mask: np.ndarray) -> tuple[float, float] | None:
    ys, xs = np.nonzero(mask)
    if ys.size == 0:
        return None
    low = ys == ys.max()
    return float(xs[low].mean()), float(ys.max())


def run(
    seconds: float = 30.0,
    train_s: float = 3.0,
    predict: bool = False,
    world_name: str = "paper",
    person_delay_s: float = 0.0,
) -> dict[str, float]:
    """Run the scenario; returns the figures."""
    world = load_world(world_name)
    spec = world.cameras[0]
    renderer = CameraRenderer(world, spec)
    model = robot_model(world.robots[0].model)
    rid = world.robots[0].id
    color = world.robots[0].color_bgr
    core = DetectorCore(DetectorConfig(cam_id=spec.id, robot_ids=(rid,), w4=W4Params(train_s=train_s)))
    fps = spec.fps
    dt = 1.0 / fps
    robot = _Robot(1.2, 0.8, 0.3)
    people = world.people
    # the person's walk is shifted so it crosses the scene while the robot drives
    person_t0 = people[0].start_s - (train_s + 4.0 + person_delay_s) if people else 0.0
    tp = fp = fn = 0
    both = picked_both = confident_both = wrong_confident_both = 0
    robot_frames = picked_robot = 0
    contact_err: list[float] = []
    proj_err: list[float] = []
    t_appear = train_s + 0.5
    n_frames = int((train_s + 0.5 + seconds) * fps)
    odom_next = 0.0
    misses = {k: 0 for k in MISS_KINDS}
    right_unsure = 0
    for i in range(n_frames):
        t = i * dt
        stamp = int(round(t * 1e9))
        present = t >= t_appear
        v = w = 0.0
        if present:
            v, w = _command(t - t_appear)
            robot.step(v, w, dt)
        while odom_next <= t:
            if present:
                core.on_odometry(
                    Odometry(stamp_ns=int(odom_next * 1e9), robot_id=rid, x_m=robot.x, y_m=robot.y,
                             theta_rad=robot.th, v_mps=v, omega_radps=w)
                )  # fmt: skip
            odom_next += 0.1
        bodies = [RobotBody(rid, model, robot.x, robot.y, robot.th, color)] if present else []
        crowd = {p.name: person_position(p, t + person_t0) for p in people} if present else {}
        r = renderer.render(t, bodies, crowd)
        predictions = None
        if predict and present:
            # what a mapping store trained on contact pixels would predict for this pose: the true contact
            # pixel, off by a few pixels, with its stated uncertainty
            tc = _true_contact(r.labels == 1)
            if tc is not None:
                predictions = {rid: ((tc[0] + 3.0, tc[1] - 3.0), 6.0)}
        res = core.step(r.image_bgr, stamp, i, predictions)
        if res.mask is None:
            continue
        truth = r.labels > 0
        pred = res.mask > 0
        tp += int(np.count_nonzero(truth & pred))
        fp += int(np.count_nonzero(~truth & pred))
        fn += int(np.count_nonzero(truth & ~pred))
        robot_mask = r.labels == 1
        robot_px = int(np.count_nonzero(robot_mask))
        person_px = int(np.count_nonzero(r.labels >= 100))
        if robot_px < 150:
            continue
        robot_frames += 1
        sighting = res.detections.robot
        ok = False
        if sighting is not None:
            blob = next(b for b in res.detections.blobs if b.track_id == sighting.track_id)
            x, y, bw, bh = blob.bbox
            inside = int(np.count_nonzero(robot_mask[y : y + bh, x : x + bw]))
            ok = inside >= 0.5 * robot_px and inside >= 0.3 * blob.area_px
        picked_robot += ok
        if person_px >= 150:
            both += 1
            picked_both += ok
            confident_both += ok and sighting is not None and sighting.confident
            wrong_confident_both += not ok and sighting is not None and sighting.confident
            if not ok:
                misses[_miss_kind(res.mask, robot_mask, r.labels >= 100, sighting, v)] += 1
            elif not sighting.confident:
                right_unsure += 1
        if ok:
            tc = _true_contact(robot_mask)
            contact_err.append(float(np.hypot(sighting.contact[0] - tc[0], sighting.contact[1] - tc[1])))
            corners = _footprint(robot, model)
            uv = renderer.ground_to_pixel(corners)
            if np.all(np.isfinite(uv)):
                lowest = uv[np.argmax(uv[:, 1])]
                proj_err.append(float(np.hypot(*(np.asarray(sighting.contact) - lowest))))
    f1 = 2 * tp / max(1, 2 * tp + fp + fn)
    return {
        "pixel_f1": round(f1, 4),
        "pixel_precision": round(tp / max(1, tp + fp), 4),
        "pixel_recall": round(tp / max(1, tp + fn), 4),
        "frames_robot_visible": robot_frames,
        "robot_picked_frac": round(picked_robot / max(1, robot_frames), 4),
        "frames_robot_and_person": both,
        "picked_when_person": picked_both,
        "confident_when_person": confident_both,
        "wrong_confident_when_person": wrong_confident_both,
        "robot_picked_when_person_frac": round(picked_both / max(1, both), 4),
        "robot_confident_when_person_frac": round(confident_both / max(1, both), 4),
        "wrong_confident_when_person_frac": round(wrong_confident_both / max(1, both), 4),
        **{f"miss_{k}": n for k, n in misses.items()},
        "right_low_confidence": right_unsure,
        "contact_err_px_median": round(float(np.median(contact_err)), 3) if contact_err else float("nan"),
        "contact_proj_err_px_median": round(float(np.median(proj_err)), 3) if proj_err else float("nan"),
    }


MISS_KINDS = ("none_reported", "merged", "robot_still", "wrong_blob")


def _miss_kind(
    mask: np.ndarray, robot_mask: np.ndarray, person_mask: np.ndarray, sighting, v_mps: float
) -> str:  # noqa: ANN001
    """Why a frame with robot and person was not picked right: no sighting; the robot's blob merged with
    the person's; the robot standing still; a wrong blob otherwise."""
    if sighting is None:
        return "none_reported"
    _, comp = cv2.connectedComponents(mask, connectivity=8)
    ids, counts = np.unique(comp[robot_mask & (comp > 0)], return_counts=True)
    if ids.size and np.count_nonzero((comp == ids[np.argmax(counts)]) & person_mask) >= 150:
        return "merged"
    return "robot_still" if abs(v_mps) < 0.02 else "wrong_blob"


def _footprint(robot: _Robot, model) -> np.ndarray:  # noqa: ANN001 - a RobotModel
    c, s = math.cos(robot.th), math.sin(robot.th)
    pts = []
    for lx in (-model.length_rear_m, model.length_front_m):
        for ly in (-model.width_m / 2, model.width_m / 2):
            pts.append((robot.x + c * lx - s * ly, robot.y + s * lx + c * ly))
    return np.array(pts)


def run_long(
    seconds: float = 80.0, delays_s: tuple[float, ...] = (0.0, 8.0, 16.0, 24.0, 32.0), predict: bool = False
) -> dict[str, object]:
    """The scenario once per person delay (the person meets the robot driving, stopped, turning, in other
    places); the pick figures over all runs together, each run's figures under `runs`."""
    runs = [run(seconds, predict=predict, person_delay_s=d) for d in delays_s]
    both = sum(r["frames_robot_and_person"] for r in runs)

    def total(key: str) -> int:
        return int(sum(r[key] for r in runs))

    out: dict[str, object] = {
        "seconds_per_run": seconds,
        "person_delays_s": list(delays_s),
        "frames_robot_and_person": both,
        "robot_picked_when_person_frac": round(total("picked_when_person") / max(1, both), 4),
        "robot_confident_when_person_frac": round(total("confident_when_person") / max(1, both), 4),
        "wrong_confident_when_person_frac": round(total("wrong_confident_when_person") / max(1, both), 4),
        **{f"miss_{k}": total(f"miss_{k}") for k in MISS_KINDS},
        "right_low_confidence": total("right_low_confidence"),
        "pixel_f1_min": min(r["pixel_f1"] for r in runs),
        "contact_err_px_median_max": max(r["contact_err_px_median"] for r in runs),
        "runs": runs,
    }
    return out


def main(argv: list[str] | None = None) -> int:
    """`intercept eval detector`: run the simulator scenario and print the figures."""
    ap = CommandParser(prog="intercept eval detector", description=__doc__.split("\n\n")[0])
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    ap.add_argument("--seconds", type=positive_float, default=30.0, help="scenario length after training")
    ap.add_argument("--predict", action="store_true", help="also feed the predicted robot pixel")
    ap.add_argument("--world", default="paper")
    ap.add_argument(
        "--no-long", action="store_true", help="skip the long run (5 x 80 s, the person meeting the robot)"
    )
    args = ap.parse_args(argv)
    out: dict[str, object] = run(args.seconds, predict=args.predict, world_name=args.world)
    if not args.no_long:
        out["long_run"] = run_long(predict=args.predict)
    print(json.dumps(out) if args.json else "\n".join(f"{k}: {v}" for k, v in out.items()))
    return 0


if __name__ == "__main__":
    sys.exit(main())
