"""`intercept bench sim`: camera render time and lockstep speed.

- `render_ms_median`: one 640×480 frame of the `paper` camera with the robot and the person in view (median
  over `--frames` renders, first one excluded). Target ≤ 10 ms (four cameras at 15 fps on one core).
  `render_cpu_ms_median`: the same in CPU time of this process (steadier when other jobs share the cores).
- `lockstep_speedup`: sim seconds per wall second for the `paper` world with one robot driving, its sonar
  ring firing (SIPs at 10 Hz read every 100 ms) and one camera rendered at 5 fps. Target ≥ 20.
- `lockstep_speedup_cpu`: the same per CPU second of this process (what it would be on an idle core; the
  wall-clock figure drops when other jobs share the machine).
- `physics_only_speedup`: the same without the camera.
"""

from __future__ import annotations

import json
import statistics
import time

from services.runtime.errors import CommandParser, positive_float, positive_int
from sim.camera import RobotBody
from sim.simulation import Simulation


def bench_render(frames: int, seed: int) -> tuple[float, float, int]:
    """Median render time (ms, wall and CPU of this process) and the image width of the paper world's
    camera."""
    sim = Simulation("paper", seed=seed)
    cam = sim.world.cameras[0]
    renderer = sim.renderer(cam.id)
    robot = sim.robot(sim.robot_ids[0])
    times, cpu = [], []
    for k in range(frames + 1):
        body = RobotBody(robot.id, robot.model, 2.0 + 0.02 * k, 2.0, 0.05 * k, robot.spec.color_bgr)
        t0, c0 = time.perf_counter(), time.process_time()
        renderer.render(10.0 + k / cam.fps, [body], {"visitor": (3.0, 2.5)})
        times.append((time.perf_counter() - t0) * 1000)
        cpu.append((time.process_time() - c0) * 1000)
    return statistics.median(times[1:]), statistics.median(cpu[1:]), cam.width


def bench_lockstep(sim_s: float, seed: int, camera_fps: float | None) -> tuple[float, float]:
    """Sim seconds per wall second and per CPU second of this process, for a driving robot (+ one camera at
    `camera_fps` if given)."""
    sim = Simulation("paper", seed=seed)
    rid = sim.robot_ids[0]
    cam_id = sim.world.cameras[0].id
    if camera_fps:
        sim.renderer(cam_id)  # the static scene is cast once per camera, outside the timed loop
    steps = int(round(sim_s / 0.1))
    frame_every = int(round(10 / camera_fps)) if camera_fps else 0
    t0, c0 = time.perf_counter(), time.process_time()
    for k in range(steps):
        sim.set_command(rid, 0.3, 0.4 if (k // 40) % 2 else -0.4)
        sim.step(0.1)
        sim.odometry(rid)
        sim.sonar(rid)
        if frame_every and k % frame_every == 0:
            sim.render(cam_id)
    return sim_s / (time.perf_counter() - t0), sim_s / max(1e-9, time.process_time() - c0)


def main(argv: list[str] | None = None) -> int:
    """Run the benchmarks; `--json` prints one JSON object."""
    p = CommandParser(prog="intercept bench sim", description=__doc__.splitlines()[0])
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--frames", type=positive_int, default=40, help="renders to time (default 40)")
    p.add_argument(
        "--sim-seconds", type=positive_float, default=30.0, help="lockstep sim time to run (default 30)"
    )
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args(argv)
    render_ms, render_cpu_ms, width = bench_render(args.frames, args.seed)
    speedup, speedup_cpu = bench_lockstep(args.sim_seconds, args.seed, camera_fps=5.0)
    physics, _ = bench_lockstep(args.sim_seconds, args.seed, camera_fps=None)
    result = {
        "render_ms_median": round(render_ms, 2),
        "render_cpu_ms_median": round(render_cpu_ms, 2),
        "render_width": width,
        "render_target_ms": 10.0,
        "lockstep_speedup": round(speedup, 1),
        "lockstep_speedup_cpu": round(speedup_cpu, 1),
        "lockstep_target": 20.0,
        "physics_only_speedup": round(physics, 1),
        "peer": "wall clock (real time = 1.0x); render target 10 ms = 4 cameras x 15 fps on one core",
    }
    if args.json:
        print(json.dumps(result))
    else:
        for k, v in result.items():
            print(f"{k}: {v}")
    return 0
