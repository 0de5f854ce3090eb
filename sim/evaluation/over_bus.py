"""`intercept eval mission --over-bus`: the mission with every service as its own process on a zenoh router,
in real time, scored against the simulator's ground truth (`sim/truth/**`).

The harness writes a deployment manifest for the world (router, simulator, and per robot a bridge, localizer
and navigator, per camera a grabber and detector, one mapping store), starts it with `intercept up`, lets
the robots wander, then clicks targets at their true pixels by publishing `Target` messages — what the
console does — and waits for each navigator's verdict. Success is judged as in the lockstep run: the robot's
body, at its true pose, covers the clicked pixel in that camera's image.
"""

from __future__ import annotations

import contextlib
import math
import signal
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import yaml

from schemas.messages import Event, EventKind, Target, TargetSource, TruthRobot
from services.runtime import Bus, BusConfig
from services.runtime.net import free_tcp_port, wait_for_port
from sim.simulation import Simulation
from sim.world import World, load_world

REPO = Path(__file__).resolve().parents[2]


def deployment(world: World, world_arg: str, seed: int, run_dir: Path) -> tuple[dict, str]:
    """A manifest running `world` on free loopback ports; returns it and the router endpoint."""
    router_port, http_port, robot_port = free_tcp_port(), free_tcp_port(), free_tcp_port()
    while robot_port + len(world.robots) > 65535:
        robot_port = free_tcp_port()
    endpoint = f"tcp/127.0.0.1:{router_port}"
    prior = world.source_path and str(Path(world.source_path).parent / world.prior_map)
    robots = [r.id for r in world.robots]
    procs: list[dict] = [
        {"name": "router", "run": ["router", "--listen", endpoint]},
        {
            "name": "sim",
            "run": ["sim", "--world", world_arg, "--seed", str(seed), "--port-base", str(robot_port),
                    "--http-port", str(http_port), "--connect", endpoint],
        },
        {"name": "mapstore", "service": "mapstore", "id": "main",
         "config": {"db_path": str(run_dir / "samples.db"), "robot_model": world.robots[0].model,
                    "robot_models": {r.id: r.model for r in world.robots}}},
    ]  # fmt: skip
    for i, spec in enumerate(world.robots):
        procs += [
            {"name": f"bridge-{spec.id}", "service": "bridge", "id": spec.id,
             "config": {"port": f"socket://127.0.0.1:{robot_port + i}", "model": spec.model}},
            {"name": f"localizer-{spec.id}", "service": "localizer", "id": spec.id,
             "config": {"map_file": prior, "model": spec.model, "seed": seed + i}},
            {"name": f"navigator-{spec.id}", "service": "navigator", "id": spec.id,
             "config": {"map_file": prior, "model": spec.model}},
        ]  # fmt: skip
    for cam in world.cameras:
        procs += [
            {"name": f"camera-{cam.id}", "service": "camera", "id": cam.id,
             "config": {"source": f"http://127.0.0.1:{http_port}/cam/{cam.id}.mjpg", "max_rate_hz": 5.0}},
            {"name": f"detector-{cam.id}", "service": "detector", "id": cam.id, "config": {"robots": robots}},
        ]  # fmt: skip
    return {"name": f"eval-{world.name}", "bus": {"connect": [endpoint]}, "processes": procs}, endpoint


@contextlib.contextmanager
def running_deployment(
    manifest: dict, endpoint: str, run_dir: Path, log_path: Path | None = None, stop_timeout_s: float = 15.0
) -> Iterator[subprocess.Popen]:
    """Write `manifest` into `run_dir`, run it with `intercept up` (output to `log_path`) until its router
    listens on `endpoint`; on exit, Ctrl-C it (kill after `stop_timeout_s`)."""
    path = run_dir / "manifest.yaml"
    path.write_text(yaml.safe_dump(manifest, sort_keys=False), encoding="utf-8")
    with open(log_path or run_dir / "up.log", "wb") as log:
        up = subprocess.Popen(
            [sys.executable, "-m", "services.cli", "up", str(path)],
            cwd=REPO,
            stdout=log,
            stderr=subprocess.STDOUT,
        )
        try:
            if not wait_for_port(int(endpoint.rsplit(":", 1)[1]), 20):
                raise RuntimeError("the deployment's router did not start")
            yield up
        finally:
            up.send_signal(signal.SIGINT)
            try:
                up.wait(timeout=stop_timeout_s)
            except subprocess.TimeoutExpired:
                up.kill()


class TruthWatch:
    """The latest true pose of each robot, and every event, from the bus."""

    def __init__(self, bus: Bus):
        self.lock = threading.Lock()
        self.poses: dict[str, TruthRobot] = {}
        self.events: list[Event] = []
        bus.subscribe(bus.keys.truth("robot", "*"), TruthRobot, self._on_truth)
        bus.subscribe(bus.keys.event("*"), Event, self._on_event)

    def _on_truth(self, msg: TruthRobot, _key: str) -> None:
        with self.lock:
            self.poses[msg.robot_id] = msg

    def _on_event(self, msg: Event, _key: str) -> None:
        with self.lock:
            self.events.append(msg)

    def verdict(self, target_id: str) -> Event | None:
        """The navigator's final word on a target, if it has spoken."""
        with self.lock:
            for e in self.events:
                if e.target_id == target_id and e.kind in (
                    EventKind.GOAL_REACHED,
                    EventKind.GOAL_REJECTED,
                    EventKind.GOAL_ABORTED,
                ):
                    return e
        return None


def run_over_bus(
    world_arg: str,
    seed: int,
    wander_minutes: float,
    targets: int,
    target_timeout_s: float = 120.0,
    log_path: Path | None = None,
) -> dict:
    """Run the distributed mission in real time; the same headline metrics as the lockstep run."""
    world = load_world(world_arg)
    truth_sim = Simulation(world, seed=seed)  # only for the camera models and free-space checks
    wall0 = time.monotonic()
    with tempfile.TemporaryDirectory(prefix="intercept-over-bus-") as tmp:
        run_dir = Path(tmp)
        manifest, endpoint = deployment(world, world_arg, seed, run_dir)
        with (
            running_deployment(manifest, endpoint, run_dir, log_path),
            Bus(BusConfig(zenoh_connect=[endpoint]), open_timeout_s=20) as bus,
        ):
            watch = TruthWatch(bus)
            time.sleep(wander_minutes * 60)
            results = _intercept_all(bus, watch, world, truth_sim, targets, target_timeout_s, seed)
    wall_s = time.monotonic() - wall0
    succ = [r["success"] for r in results]
    dists = [
        r["final_dist_m"] for r in results if r["outcome"] != "rejected" and r["final_dist_m"] is not None
    ]
    return {
        "world": world.name,
        "seed": seed,
        "mode": "over-bus",
        "targets": len(results),
        "success_frac": round(sum(succ) / len(succ), 4) if succ else None,
        "final_dist_m_median": round(float(np.median(dists)), 4) if dists else None,
        "final_dist_m_p95": round(float(np.percentile(dists, 95)), 4) if dists else None,
        "wall_s": round(wall_s, 1),
        "sim_s": round(wall_s, 1),
        "target_results": results,
    }


def _intercept_all(bus, watch, world, truth_sim, n, timeout_s, seed) -> list[dict]:  # noqa: ANN001
    from sim.camera import RobotBody

    rng = np.random.default_rng(seed + 12345)
    prior = world.load_prior_map()
    robots = [r.id for r in world.robots]
    results = []
    chosen = 0
    tries = 0
    while chosen < n and tries < 500 * max(n, 1):
        tries += 1
        cam = world.cameras[int(rng.integers(len(world.cameras)))]
        x0, y0, x1, y1 = prior.bounds()
        xy = np.array([[rng.uniform(x0, x1), rng.uniform(y0, y1)]])
        if not truth_sim.is_free(float(xy[0, 0]), float(xy[0, 1])):
            continue
        renderer = truth_sim.renderer(cam.id)
        px = renderer.ground_to_pixel(xy)[0]
        if not (
            np.isfinite(px).all()
            and renderer.ground_visible(xy)[0]
            and 2 <= px[0] <= cam.width - 3
            and 2 <= px[1] <= cam.height - 3
        ):
            continue
        rid = robots[chosen % len(robots)]
        target = Target(
            stamp_ns=time.time_ns(),
            target_id=f"eval{seed}-{chosen}",
            cam_id=cam.id,
            pixel=(float(px[0]), float(px[1])),
            source=TargetSource.CLI,
            robot_id=rid,
        )
        chosen += 1
        bus.put(bus.keys.target(cam.id), target, kind="command")
        t0 = time.monotonic()
        verdict = None
        while time.monotonic() - t0 < timeout_s and verdict is None:
            time.sleep(0.2)
            verdict = watch.verdict(target.target_id)
        with watch.lock:
            pose = watch.poses.get(rid)
        final = None if pose is None else math.hypot(pose.x_m - xy[0, 0], pose.y_m - xy[0, 1])
        covered = False
        if pose is not None:
            spec = next(r for r in world.robots if r.id == rid)
            body = RobotBody(
                rid, truth_sim.robot(rid).model, pose.x_m, pose.y_m, pose.theta_rad, spec.color_bgr
            )
            render = renderer.render(0.0, [body], {}, noise=False)
            covered = bool(render.labels[int(round(px[1])), int(round(px[0]))] == 1)
        outcome = "timeout" if verdict is None else verdict.kind.value.removeprefix("goal_")
        results.append(
            {"robot": rid, "cam": cam.id, "outcome": outcome, "success": covered,
             "final_dist_m": None if final is None else round(final, 3), "time_s": round(time.monotonic() - t0, 1),
             "reason": "" if verdict is None else verdict.text[:160]}
        )  # fmt: skip
    return results
