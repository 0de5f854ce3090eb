"""The simulation: a world's robots, people and cameras advanced on one clock.

`Simulation` is the lockstep API (advance by dt, read sonar / odometry / frames, set commands) the evaluation
harness uses; `RealtimeRunner` drives the very same `Simulation.step` from the wall clock (× rate) for
`intercept sim`. Physics runs at a fixed internal step (`physics_dt_s`, 20 ms = 50 Hz), whatever dt the caller asks
for, so both modes produce the same motion.
"""

from __future__ import annotations

import math
import threading
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from schemas.robot_model import robot_model
from sim.geometry import Scene, world_segments
from sim.people import Pedestrians
from sim.robot import SimRobot
from sim.world import World, load_world

if TYPE_CHECKING:
    from sim.robot import SipSnapshot


class Simulation:
    """A world stepped in fixed physics steps; thread-safe through `lock` (held by `step`)."""

    def __init__(
        self, world: World | str | Path, seed: int = 0, physics_dt_s: float = 0.02, sip_period_s: float = 0.1
    ) -> None:
        self.world = world if isinstance(world, World) else load_world(world)
        self.seed = seed
        self.physics_dt_s = physics_dt_s
        self.lock = threading.RLock()
        self.segments = world_segments(self.world, include_clutter=True)
        reach_m = max(robot_model(r.model).sonar_max_range_m for r in self.world.robots) + 0.05
        self.scene = Scene(self.segments, reach_m=reach_m, oriented=True)
        root = np.random.SeedSequence([self.world.seed, seed])
        child = root.spawn(len(self.world.robots))
        self.robots: dict[str, SimRobot] = {}
        for spec, ss in zip(self.world.robots, child, strict=True):
            self.robots[spec.id] = SimRobot(
                spec=spec,
                model=robot_model(spec.model),
                rng=np.random.default_rng(ss),
                sip_period_s=sip_period_s,
            )
        self._steps = 0
        self._t_target_s = 0.0
        self._renderers: dict[str, Any] = {}
        self._renderers_lock = threading.Lock()
        self._renderer_locks: dict[str, threading.Lock] = {}
        self.pedestrians = Pedestrians(self.world, self.scene.clearance_m)
        self._people_radius = {p.name: p.radius_m for p in self.world.people}
        self._people: dict[str, tuple[float, float]] = self.pedestrians.positions()

    # ---------------------------------------------------------------------------------------- clock
    @property
    def t_s(self) -> float:
        """Sim time, seconds since start."""
        return self._steps * self.physics_dt_s

    def step(self, dt_s: float) -> None:
        """Advance sim time by `dt_s` (whole physics steps; a remainder carries over to the next call)."""
        if not math.isfinite(dt_s) or dt_s < 0:
            raise ValueError(f"dt_s must be a finite non-negative number, got {dt_s!r}")
        with self.lock:
            self._t_target_s += dt_s
            n = int(math.floor(self._t_target_s / self.physics_dt_s + 1e-6)) - self._steps
            for _ in range(n):
                self._physics_step()
            for robot in self.robots.values():
                robot.resolve_sonar()

    def _physics_step(self) -> None:
        t = self.t_s
        dt = self.physics_dt_s
        robots = list(self.robots.values())
        self._people = self._people_at((self._steps + 1) * dt, robots)
        circles = self.people_circles()
        for robot in robots:
            others = [
                (o.x_m, o.y_m, o.model.radius_m) for o in robots if o is not robot
            ]  # other robots are obstacles too
            obstacles = circles
            if others:
                obstacles = np.vstack([circles, np.asarray(others)]) if len(circles) else np.asarray(others)
            robot.step(t, dt, self.scene, obstacles)
        self._steps += 1

    # ---------------------------------------------------------------------------------------- people
    def _people_at(self, t_next_s: float, robots: list[SimRobot]) -> dict[str, tuple[float, float]]:
        """Step the people to `t_next_s`: they walk their paths and wait for (or step round) the robot
        bodies where these are now (see sim/people.py)."""
        if not self.world.people:
            return {}
        bodies = np.asarray([(r.x_m, r.y_m, r.model.radius_m) for r in robots], dtype=np.float64)
        self.pedestrians.step(t_next_s, self.physics_dt_s, bodies)
        return self.pedestrians.positions()

    def people(self) -> dict[str, tuple[float, float]]:
        """People on stage now: name -> (x m, y m)."""
        return dict(self._people)

    def people_circles(self) -> np.ndarray:
        """People on stage as a (K, 3) array of x m, y m, radius m."""
        radius = self._people_radius
        rows = [(x, y, radius[name]) for name, (x, y) in self._people.items()]
        return np.asarray(rows, dtype=np.float64).reshape(-1, 3)

    # ---------------------------------------------------------------------------------------- robots
    @property
    def robot_ids(self) -> list[str]:
        """The world's robot ids in world-file order."""
        return list(self.robots)

    def robot(self, robot_id: str) -> SimRobot:
        """A robot by id (KeyError naming the known ids otherwise)."""
        try:
            return self.robots[robot_id]
        except KeyError:
            raise KeyError(
                f"no robot {robot_id!r} in world {self.world.name!r} (have {self.robot_ids})"
            ) from None

    def true_pose(self, robot_id: str) -> tuple[float, float, float]:
        """The robot's true pose on the map: (x m, y m, theta rad)."""
        r = self.robot(robot_id)
        return r.x_m, r.y_m, r.theta_rad

    def odometry(self, robot_id: str) -> tuple[float, float, float]:
        """The robot's dead-reckoned pose (x m, y m, theta rad), starting at (0, 0, 0) like the firmware's."""
        r = self.robot(robot_id)
        return r.odom_x_m, r.odom_y_m, r.odom_theta_rad

    def sonar(self, robot_id: str) -> dict[int, float]:
        """The newest reading of each transducer that has fired: sonar number -> range m."""
        return {i: s.range_m for i, s in self.robot(robot_id).latest_sonar.items()}

    def snapshots_since(self, robot_id: str, seq: int) -> list[SipSnapshot]:
        """The robot's SIP snapshots (one per 100 ms) newer than `seq`; the last 60 s are kept."""
        with self.lock:
            return self.robot(robot_id).snapshots_after(seq)

    def set_command(self, robot_id: str, v_mps: float, omega_radps: float) -> None:
        """Velocity set-point for a robot (as VEL + RVEL would set)."""
        with self.lock:
            self.robot(robot_id).command_velocity(v_mps, omega_radps)

    def press_estop_button(self, robot_id: str, pressed: bool = True) -> None:
        """The robot's physical E-stop button: pressing it cuts motor power and disables the motors (SIP flag
        bit 5 while pressed); after release the motors stay disabled until the client sends ENABLE 1."""
        with self.lock:
            robot = self.robot(robot_id)
            robot.estop_pressed = pressed
            if pressed:
                robot.motors_enabled = False

    def is_free(self, x_m: float, y_m: float, robot_id: str | None = None) -> bool:
        """Whether a robot body (default radius 0.25 m) fits at (x, y) inside the outline and off all faces
        (the test a world's robot starts pass when it is loaded: `sim.world_check.body_fits`)."""
        from sim.world_check import body_fits

        radius = self.robot(robot_id).model.radius_m if robot_id else 0.25
        return body_fits(self.world, self.scene, x_m, y_m, radius) is None

    # ---------------------------------------------------------------------------------------- cameras
    def robot_bodies(self) -> list[Any]:
        """The robots as the camera renderer draws them (`sim.camera.RobotBody`)."""
        from sim.camera import RobotBody

        return [
            RobotBody(r.id, r.model, r.x_m, r.y_m, r.theta_rad, r.spec.color_bgr)
            for r in self.robots.values()
        ]

    def renderer(self, cam_id: str, cancel: threading.Event | None = None) -> Any:
        """The (cached) camera renderer of a camera in the world; built once even when threads ask together.
        Setting `cancel` while it is being built raises `sim.camera_scene.CastCancelled`."""
        specs = {c.id: c for c in self.world.cameras}
        if cam_id not in specs:
            raise KeyError(f"no camera {cam_id!r} in world {self.world.name!r} (have {list(specs)})")
        with self._renderers_lock:
            build_lock = self._renderer_locks.setdefault(cam_id, threading.Lock())
        with build_lock:
            if cam_id not in self._renderers:
                from sim.camera import CameraRenderer

                self._renderers[cam_id] = CameraRenderer(
                    self.world, specs[cam_id], seed=self.seed, cancel=cancel
                )
        return self._renderers[cam_id]

    def render(self, cam_id: str) -> Any:
        """What camera `cam_id` sees now: a `sim.camera.Render` (image_bgr, labels, shadow_mask)."""
        with self.lock:
            t, bodies, people = self.t_s, self.robot_bodies(), self.people()
        return self.renderer(cam_id).render(t, bodies, people)


class RealtimeRunner:
    """Steps a `Simulation` from the wall clock × `rate` on its own thread."""

    def __init__(self, sim: Simulation, rate: float = 1.0, max_lag_s: float = 0.5) -> None:
        if not (rate > 0 and math.isfinite(rate)):
            raise ValueError(f"rate must be > 0, got {rate!r}")
        self.sim = sim
        self.rate = rate
        self.max_lag_s = max_lag_s
        self.stopping = threading.Event()
        self._thread = threading.Thread(target=self._run, name="sim-physics", daemon=True)

    def start(self) -> RealtimeRunner:
        """Start stepping; returns self."""
        self._thread.start()
        return self

    def stop(self, timeout_s: float = 2.0) -> None:
        """Stop stepping and wait (at most `timeout_s`) for the thread."""
        self.stopping.set()
        if self._thread.is_alive():
            self._thread.join(timeout=timeout_s)

    def _run(self) -> None:
        wall0 = time.monotonic()
        sim0 = self.sim.t_s
        while not self.stopping.is_set():
            target = sim0 + (time.monotonic() - wall0) * self.rate
            lag = target - self.sim.t_s
            if (
                lag > self.max_lag_s * self.rate
            ):  # fell far behind (e.g. suspended): skip ahead of the backlog
                wall0 = time.monotonic()
                sim0 = self.sim.t_s
                lag = 0.0
            if lag >= self.sim.physics_dt_s:
                self.sim.step(min(lag, 0.05 * self.rate))
            else:
                time.sleep(max(0.0005, (self.sim.physics_dt_s - lag) / self.rate))
