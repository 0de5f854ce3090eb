"""`intercept bench soak`: the whole system on one host for N minutes — 4 cameras at 15 fps (640 × 480) and 2
robots — and what it costs: memory growth per process, dropped frames, frame → detection latency, drops.

The deployment is the over-bus mission's (`sim.evaluation.over_bus.deployment`: router, simulator, per robot
a bridge, localizer and navigator, per camera a grabber and detector, one mapping store) on the simulator's
office world (2 robots, 2 corridor cameras) with two more corridor cameras added, every camera grabbed at
15 fps. It runs under `intercept up` on loopback; this process watches from the bus:

- **dropped frames** per camera: frames its grabber published (its health's `published`, less its own health
  reports) against the Detections the bench received for frames stamped in the same interval (the detector
  publishes one per frame it processed; a frame lost on the bus or superseded in the detector's queue has none);
- **latency**: a frame's capture stamp (`stamp_ns`, wall clock at receipt from the camera) to the arrival of
  its Detections here, p50/p95/p99;
- **RSS** of every process of the deployment (`/proc/<pid>/status`), after the warm-up and at the end, and
  their CPU share over the window; a process restarted meanwhile is reported as such;
- **health drop counters** (`dropped`, by reason) of every service over the window.

Defaults: a 30 s warm-up in which the detectors train their background for 20 s (theirs is 60 s);
`--minutes 0.2 --warmup-s 8 --train-s 2` is a smoke run (about 30 s). Figures on a shared 2-core machine are load-bound: say so.
"""

from __future__ import annotations

import json
import os
import tempfile
import threading
import time
from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import yaml

from schemas.messages import CorrespondenceSample, Detections, Health, PoseEstimate
from services.deploy.procs import launched, usage
from services.runtime import Bus, BusConfig
from services.runtime.errors import CommandParser, non_negative_float, positive_float
from sim.evaluation.over_bus import deployment, running_deployment
from sim.world import load_world

FPS = 15.0
#: Two more corridor cameras for the office world, looking along the corridor from its middle.
EXTRA_CAMERAS = [
    {"id": "cam2", "fx": 500.0, "fy": 500.0, "position_m": [7.0, 4.15, 2.8], "look_at_m": [1.5, 5.0, 0.0]},
    {"id": "cam3", "fx": 500.0, "fy": 500.0, "position_m": [7.0, 5.85, 2.8], "look_at_m": [12.5, 5.0, 0.0]},
]


def soak_world(out_dir: Path) -> Path:
    """The office world with four cameras at 15 fps, written next to nothing: its prior map path is absolute."""
    src = load_world("office")
    data = yaml.safe_load(Path(src.source_path).read_text(encoding="utf-8"))
    data["name"] = "office4"
    data["prior_map"] = str(Path(src.source_path).parent / data["prior_map"])
    base = {
        k: v for k, v in data["cameras"][0].items() if k not in ("id", "position_m", "look_at_m", "roll_rad")
    }
    data["cameras"] += [{**base, "distortion": [0.0] * 5, **cam} for cam in EXTRA_CAMERAS]
    for cam in data["cameras"]:
        cam.update(width=640, height=480, fps=FPS)
    path = out_dir / "office4.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False), encoding="utf-8")
    return path


def percentiles_ms(latencies_ns: list[int]) -> dict[str, float | None]:
    """p50/p95/p99/max of latencies, in ms (None when there are none)."""
    if not latencies_ns:
        return {"p50": None, "p95": None, "p99": None, "max": None}
    a = np.asarray(latencies_ns, dtype=np.float64) / 1e6
    p50, p95, p99 = np.percentile(a, [50, 95, 99])
    return {"p50": round(p50, 1), "p95": round(p95, 1), "p99": round(p99, 1), "max": round(float(a.max()), 1)}


@dataclass
class Watch:
    """What the bench hears on the bus: detections (frame stamp, arrival), health reports, poses, samples."""

    detections: dict[str, list[tuple[int, int]]] = field(default_factory=lambda: defaultdict(list))
    health: dict[str, list[Health]] = field(default_factory=lambda: defaultdict(list))
    poses: dict[str, int] = field(default_factory=lambda: defaultdict(int))
    samples: int = 0
    lock: threading.Lock = field(default_factory=threading.Lock)

    def attach(self, bus: Bus) -> None:
        """Subscribe to what the figures need (no frames: they would load the machine being measured)."""
        k = bus.keys
        bus.subscribe(k.detections("*"), Detections, self._on_detections)
        bus.subscribe(k.health("*", "*"), Health, self._on_health)
        bus.subscribe(k.pose("*"), PoseEstimate, self._on_pose)
        bus.subscribe(k.sample("*"), CorrespondenceSample, self._on_sample)

    def _on_detections(self, m: Detections, _key: str) -> None:
        now = time.time_ns()
        with self.lock:
            self.detections[m.cam_id].append((m.stamp_ns, now))

    def _on_health(self, m: Health, _key: str) -> None:
        with self.lock:
            self.health[f"{m.service}-{m.instance_id}"].append(m)

    def _on_pose(self, m: PoseEstimate, _key: str) -> None:
        with self.lock:
            self.poses[m.robot_id] += 1

    def _on_sample(self, _m: CorrespondenceSample, _key: str) -> None:
        with self.lock:
            self.samples += 1


def camera_figures(watch: Watch, cam: str, t0_ns: int, t1_ns: int) -> dict:
    """Frames published vs detected for one camera between its first health report after `t0_ns` and its last
    before `t1_ns`, and the latency of the detections in that interval."""
    with watch.lock:
        reports = [h for h in watch.health.get(f"camera-{cam}", []) if t0_ns <= h.stamp_ns <= t1_ns]
        dets = list(watch.detections.get(cam, []))
    if len(reports) < 2:
        return {"error": "fewer than two health reports from the camera in the window"}
    a, b = reports[0], reports[-1]
    if a.pid != b.pid:
        return {"error": "the camera restarted during the window"}
    published = b.published - a.published - (len(reports) - 1)  # less its own health reports
    inside = [(s, r) for s, r in dets if a.stamp_ns <= s < b.stamp_ns]
    window_s = (b.stamp_ns - a.stamp_ns) / 1e9
    return {
        "interval_s": round(window_s, 1),
        "frames_published": published,
        "published_fps": round(published / window_s, 2),
        "frames_detected": len(inside),
        "dropped": published - len(inside),
        "dropped_frac": round((published - len(inside)) / published, 4) if published else None,
        "latency_ms": percentiles_ms([r - s for s, r in inside]),
    }


def health_drops(watch: Watch, t0_ns: int, t1_ns: int) -> dict[str, dict]:
    """Per service instance: drops (total and by reason) between its first and last report in the window."""
    out: dict[str, dict] = {}
    with watch.lock:
        items = {name: [h for h in hs if t0_ns <= h.stamp_ns <= t1_ns] for name, hs in watch.health.items()}
    for name, reports in sorted(items.items()):
        if len(reports) < 2:
            continue
        a, b = reports[0], reports[-1]
        if a.pid != b.pid:
            out[name] = {"restarted": True, "dropped_since_restart": b.dropped}
            continue
        reasons = {r: n - a.drop_reasons.get(r, 0) for r, n in b.drop_reasons.items()}
        out[name] = {
            "dropped": b.dropped - a.dropped,
            "errors": b.errors - a.errors,
            "by_reason": {r: n for r, n in sorted(reasons.items()) if n},
        }
    return out


# ----------------------------------------------------------------------------------------------- processes


def process_usage(launcher_pid: int) -> dict[str, dict]:
    """Each process the launcher runs: name -> {pid, rss_mb, cpu_s}."""
    out: dict[str, dict] = {}
    for name, pid in launched(launcher_pid).items():
        u = usage(pid)
        if u is not None:
            out[name] = {"pid": pid, "rss_mb": u[0], "cpu_s": u[1]}
    return out


def usage_figures(
    start: dict[str, dict], end: dict[str, dict], series: dict[str, list[float]], window_s: float
) -> dict:
    """RSS start → end, its peak and its course (at each tenth of the window) per process, from `series`
    (RSS sampled every few seconds), and the process's CPU share of one core over the window."""
    out = {}
    for name in sorted(set(start) | set(end)):
        a, b = start.get(name), end.get(name)
        if a is None or b is None or a["pid"] != b["pid"]:
            out[name] = {"restarted_or_missing": True}
            continue
        tenths = _tenths(series.get(name) or [a["rss_mb"], b["rss_mb"]])
        out[name] = {
            "rss_mb_start": round(a["rss_mb"], 1),
            "rss_mb_end": round(b["rss_mb"], 1),
            "rss_mb_growth": round(b["rss_mb"] - a["rss_mb"], 1),
            "rss_mb_peak": round(max(series.get(name) or [b["rss_mb"]]), 1),
            "rss_mb_by_tenth": tenths,
            "rss_mb_growth_after_first_tenth": round(tenths[-1] - tenths[1], 1),  # past warm-up steps
            "cpu_core_frac": round((b["cpu_s"] - a["cpu_s"]) / window_s, 3),
        }
    return out


def _tenths(values: list[float]) -> list[float]:
    idx = np.linspace(0, len(values) - 1, 11).round().astype(int)
    return [round(values[i], 1) for i in idx]


def run_soak(
    minutes: float, warmup_s: float, seed: int, train_s: float | None, log_path: Path | None
) -> dict:
    """Run the soak; returns the figures."""
    with tempfile.TemporaryDirectory(prefix="intercept-soak-") as tmp:
        run_dir = Path(tmp)
        world_path = soak_world(run_dir)
        world = load_world(world_path)
        manifest, endpoint = deployment(world, str(world_path), seed, run_dir)
        manifest["name"] = "soak"
        for p in manifest["processes"]:
            if p.get("service") == "camera":
                p["config"]["max_rate_hz"] = FPS
            if p.get("service") == "detector" and train_s is not None:
                p["config"]["train_s"] = train_s
        with (
            running_deployment(manifest, endpoint, run_dir, log_path, stop_timeout_s=20) as up,
            Bus(BusConfig(zenoh_connect=[endpoint]), open_timeout_s=20) as bus,
        ):
            watch = Watch()
            watch.attach(bus)
            time.sleep(warmup_s)
            t0_ns, t0 = time.time_ns(), time.monotonic()
            start = process_usage(up.pid)
            series = {n: [u["rss_mb"]] for n, u in start.items()}
            while time.monotonic() - t0 < minutes * 60:
                time.sleep(min(5.0, max(0.0, minutes * 60 - (time.monotonic() - t0))))
                for n, u in process_usage(up.pid).items():
                    series.setdefault(n, []).append(u["rss_mb"])
            end = process_usage(up.pid)
            t1_ns, window_s = time.time_ns(), time.monotonic() - t0
            time.sleep(2.5)  # the last health reports of the window, and late detections
    cams = [c.id for c in world.cameras]
    per_cam = {c: camera_figures(watch, c, t0_ns, t1_ns) for c in cams}
    with watch.lock:
        all_lat = [r - s for c in cams for s, r in watch.detections.get(c, []) if t0_ns <= s < t1_ns]
        poses, samples = dict(watch.poses), watch.samples
    published = sum(f.get("frames_published", 0) for f in per_cam.values())
    detected = sum(f.get("frames_detected", 0) for f in per_cam.values())
    return {
        "minutes": round(window_s / 60, 2),
        "world": "office + cam2, cam3 (4 cameras 640x480 at 15 fps; robots r1, r2)",
        "warmup_s": warmup_s,
        "detector_train_s": train_s,
        "cameras": per_cam,
        "frames_published": published,
        "frames_dropped": published - detected,
        "dropped_frac": round((published - detected) / published, 4) if published else None,
        "latency_ms": percentiles_ms(all_lat),
        "processes": usage_figures(start, end, series, window_s),
        "health_drops": health_drops(watch, t0_ns, t1_ns),
        "poses_received": poses,
        "samples_committed": samples,
        "cpu_count": os.cpu_count(),
        "loadavg_end": [round(x, 2) for x in os.getloadavg()],
        "peer": "frames: each grabber's own published count (its health) vs Detections received here for frames "
        "stamped in the same interval; latency: the frame's capture stamp vs the Detections' arrival here",
    }


def main(argv: list[str]) -> int:
    """`intercept bench soak [--minutes N] [--json]`."""
    p = CommandParser(prog="intercept bench soak", description=__doc__.splitlines()[0])
    p.add_argument(
        "--minutes", type=positive_float, default=10.0, help="measured window after the warm-up (default 10)"
    )
    p.add_argument(
        "--warmup-s",
        type=non_negative_float,
        default=30.0,
        help="seconds before the window starts (default 30)",
    )
    p.add_argument(
        "--train-s",
        type=non_negative_float,
        default=20.0,
        help="detectors' empty-scene training (default 20 s)",
    )
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--log", type=Path, default=None, help="write the deployment's output here")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    args = p.parse_args(argv)
    figures = run_soak(args.minutes, args.warmup_s, args.seed, args.train_s, args.log)
    if args.json:
        print(json.dumps(figures))
        return 0
    print(f"soak: {figures['minutes']} min, {figures['world']}")
    for cam, f in figures["cameras"].items():
        lat = f.get("latency_ms", {})
        print(
            f"  {cam}: {f.get('frames_published')} frames published ({f.get('published_fps')} fps), "
            f"{f.get('dropped')} dropped; latency p50 {lat.get('p50')} p95 {lat.get('p95')} p99 {lat.get('p99')} ms"
        )
    for name, u in figures["processes"].items():
        print(f"  {name}: {u}")
    return 0
