"""`intercept eval mission`: the whole intercept as deployed, measured against the simulator's ground truth.

Every service runs through its own adapter (`start(ctx, settings)`) with the settings `deploy/sim.yaml` gives
it (`deployment.py`: more robots and cameras are more instances of the same services), on the lockstep
transport: an in-process bus and a virtual clock the simulator advances (`services.runtime.lockstep`), far
faster than real time. The bridges speak ARCOS to the simulated robots over in-memory lines and the cameras
encode the rendered images as the camera service does (`devices.py`); only the transport and the clock differ
from a site. Phases, as in the published experiment:

1. **Wander** (`--wander-minutes`): the robots explore; the localizers converge; each camera's table fills
   from (detection, pose) pairs.
2. **Targets** (`--targets N`): random reachable floor points that some camera sees are "clicked" at their
   true pixel in that camera (a Target on the bus, as the console sends it); each robot in turn intercepts
   its targets. A target succeeds when the robot's body covers the clicked pixel in that camera's image (the
   published criterion), judged on the rendered truth labels of that frame drawn with that robot's body alone
   (a person waiting in front of it, or the other robot passing, hides it but does not undo the arrival);
   each target also says what the camera showed at the pixel.

Metrics (one JSON object with `--json`; a PNG report): localization convergence and tracking error; coverage
over time; ground-click error of the published bucket method and of the default method, asked of the mapping
store one lookup per floor pixel as a client asks; per target success, final distance to the true ground
point and time against the shortest-path time at cruise speed; the detector's robot-pick rate; all per camera
and per robot; and how the run was wired: `wiring`, `camera_fps` per camera, and per service instance its
`settings_digest` and the fields the world changed from the manifest.
"""

from __future__ import annotations

import argparse
import concurrent.futures
import json
import logging
import math
import multiprocessing
import shutil
import sys
import tempfile
import time
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from schemas.messages import (
    Coverage,
    Detections,
    Event,
    EventKind,
    LookupReply,
    LookupRequest,
    NavigatorState,
    Odometry,
    PoseEstimate,
    Target,
    TargetSource,
)
from schemas.robot_model import robot_model
from services.localizer.particle_filter import PROFILES
from services.navigator.grid import rasterize
from services.navigator.planner import path_length_m, plan
from services.runtime.context import ServiceContext
from services.runtime.errors import (
    CommandParser,
    non_negative_float,
    non_negative_int,
    positive_float,
    positive_int,
)
from services.runtime.lockstep import LockstepHub
from services.runtime.service import load_adapter
from sim.evaluation.deployment import MANIFEST, Instance, mission_instances
from sim.evaluation.devices import SimDevices
from sim.evaluation.stack import EPOCH_NS, stamp_ns
from sim.simulation import Simulation
from sim.truth import label_legend
from sim.world import World, load_world

COVERAGE_PERIOD_S = 15.0
COVERAGE_SUBSAMPLE = 4  # coverage over time asks about every 4th floor point (the final figures ask all)
FLOOR_STEP_M = 0.1  # spacing of the ground points used to measure clicks and coverage


@dataclass
class TargetResult:
    """One intercepted (or missed) target."""

    robot_id: str
    cam_id: str
    pixel: tuple[float, float]
    ground: tuple[float, float]
    outcome: str  # reached, rejected, aborted, timeout
    success: bool
    final_dist_m: float
    time_s: float
    shortest_time_s: float
    reason: str = ""
    seen_at_pixel: str = (
        ""  # what the camera showed at the clicked pixel at the end (truth legend, or background)
    )
    miss_px: float = 0.0  # how far the robot's silhouette was from the clicked pixel (0 when covered)
    converged_frac: float = 1.0  # share of the target's steps the robot's localizer said it was converged
    travelled_m: float = 0.0  # how far the robot really drove for it
    first_goal_err_m: float | None = None  # true ground point to the first goal accepted for it (None: none)


@dataclass
class Truth:
    """Ground truth and what the harness heard on the bus while running (never shown to the services)."""

    history: dict[str, deque] = field(default_factory=dict)
    path: dict[str, list[tuple[float, float]]] = field(default_factory=dict)
    track_err_m: dict[str, list[float]] = field(default_factory=dict)
    heading_err_rad: dict[str, list[float]] = field(default_factory=dict)
    picks: dict[str, list[int]] = field(default_factory=dict)  # per camera: [robot visible, picked right]
    picks_with_person: dict[str, list[int]] = field(default_factory=dict)
    picks_ready: dict[str, list[int]] = field(default_factory=dict)  # the same once the model is trained
    picks_ready_with_person: dict[str, list[int]] = field(default_factory=dict)
    confident: dict[str, list[int]] = field(default_factory=dict)  # per camera: [confident sightings, wrong]
    coverage: dict[str, list[tuple[float, float]]] = field(default_factory=dict)  # (t_s, frac)


class Mission:
    """One run of the mission in one world with one seed: the deployed services on the lockstep transport."""

    def __init__(
        self,
        world: World | str,
        seed: int = 0,
        camera_fps: float | None = None,
        db_path: str | Path | None = None,
        manifest: Path = MANIFEST,
        localizer_profile: str | None = None,
    ) -> None:
        self.world = world if isinstance(world, World) else load_world(world)
        self.seed = seed
        self.sim = Simulation(self.world, seed=seed)
        self.prior = self.world.load_prior_map()
        self.hub = LockstepHub(start_ns=stamp_ns(0.0))
        self.devices = SimDevices(self.sim)
        if db_path is None:
            shm = Path("/dev/shm")
            self._tmp = tempfile.mkdtemp(prefix="intercept-mission-", dir=shm if shm.is_dir() else None)
            db_path = Path(self._tmp) / "samples.db"
        self.instances: list[Instance] = mission_instances(
            self.world, self.devices.robot_url, self.devices.camera_url, Path(db_path), manifest
        )
        if localizer_profile is not None:
            for inst in self.instances:
                if inst.service == "localizer" and inst.config.get("profile") != localizer_profile:
                    inst.config["profile"] = inst.overrides["profile"] = localizer_profile
        self.digests: dict[str, str] = {}
        self.overrides: dict[str, dict] = {}
        self.contexts: dict[str, ServiceContext] = {}
        self.settings: dict[str, object] = {}
        self.robot_ids = [r.id for r in self.world.robots]
        self.camera_fps = {c.id: min(camera_fps or c.fps, c.fps) for c in self.world.cameras}
        self.truth = Truth()
        self._listen()
        for inst in self.instances:
            self._start(inst)
        self.hub.settle()
        nav = self.settings[f"navigator/{self.robot_ids[0]}"]
        model = robot_model(self.world.robots[0].model)
        self.grid = rasterize(
            self.prior,
            nav.grid_resolution_m,  # type: ignore[attr-defined]
            model.radius_m + nav.inflation_margin_m,  # type: ignore[attr-defined]
        )
        for rid in self.robot_ids:
            self.truth.history[rid] = deque(maxlen=64)
            self.truth.path[rid] = []
            self.truth.track_err_m[rid] = []
            self.truth.heading_err_rad[rid] = []
        for cid in self.camera_fps:
            for tally in (
                self.truth.picks,
                self.truth.picks_with_person,
                self.truth.picks_ready,
                self.truth.picks_ready_with_person,
                self.truth.confident,
            ):
                tally[cid] = [0, 0]
            self.truth.coverage[cid] = []
        self.floor = {cid: self._visible_floor(cid) for cid in self.camera_fps}
        self._frame_index = dict.fromkeys(self.camera_fps, 0)
        self._next_coverage_s = 0.0
        self._robot_label = {rid: i + 1 for i, rid in enumerate(self.robot_ids)}
        self._legend = label_legend(self.world)

    # ---------------------------------------------------------------------------------------- wiring
    def _start(self, inst: Instance) -> None:
        adapter = load_adapter(inst.service)
        service = getattr(adapter, "SERVICE", inst.service)
        settings = adapter.Settings.load(service, None, inst.config)
        ctx = self.hub.context(service, inst.instance_id)
        ctx.devices = self.devices.for_context(ctx)
        adapter.start(ctx, settings)
        name = f"{service}/{inst.instance_id}"
        self.contexts[name] = ctx
        self.digests[name] = settings.digest()
        self.overrides[name] = inst.overrides
        self.settings[name] = settings

    def _listen(self) -> None:
        """What the harness hears on the bus: poses, odometry, detections, navigator state, coverage, events."""
        self.bus = self.hub.bus("evaluation")
        keys = self.bus.keys
        self.last_pose: dict[str, PoseEstimate] = {}
        self.converged_at_s: dict[str, float | None] = dict.fromkeys(self.robot_ids)
        self.stalls = dict.fromkeys(self.robot_ids, 0)
        self._stalled = dict.fromkeys(self.robot_ids, False)
        self.explored = dict.fromkeys(self.robot_ids, 0.0)
        self.samples: dict[str, int] = {}
        self.err_est: dict[str, float | None] = {}  # the mapping store's own error estimate per camera
        self.events: list[Event] = []
        self._labels: dict[str, dict[int, np.ndarray]] = {c.id: {} for c in self.world.cameras}
        self.bus.subscribe(keys.pose("*"), PoseEstimate, self._on_pose)
        self.bus.subscribe(keys.odom("*"), Odometry, self._on_odom)
        self.bus.subscribe(keys.detections("*"), Detections, self._on_detections)
        self.bus.subscribe(keys.nav("*"), NavigatorState, self._on_nav)
        self.bus.subscribe(keys.coverage("*"), Coverage, self._on_coverage)
        self.bus.subscribe(keys.event("*"), Event, lambda e, _k: self.events.append(e))

    def _on_pose(self, pose: PoseEstimate, _key: str) -> None:
        rid = pose.robot_id
        self.last_pose[rid] = pose
        if not pose.converged or rid not in self.truth.history:
            return
        t_s = (pose.stamp_ns - EPOCH_NS) / 1e9
        if self.converged_at_s[rid] is None:
            self.converged_at_s[rid] = t_s
        tx, ty, tth = self._truth_at(rid, t_s)
        self.truth.track_err_m[rid].append(math.hypot(pose.x_m - tx, pose.y_m - ty))
        self.truth.heading_err_rad[rid].append(
            abs(math.atan2(math.sin(pose.theta_rad - tth), math.cos(pose.theta_rad - tth)))
        )

    def _on_odom(self, odom: Odometry, _key: str) -> None:
        # Counted as the navigator counts a stall: each time a wheel starts stalling.
        stalled = odom.left_stall or odom.right_stall
        if stalled and not self._stalled.get(odom.robot_id, True):
            self.stalls[odom.robot_id] += 1
        self._stalled[odom.robot_id] = stalled

    def _on_nav(self, state: NavigatorState, _key: str) -> None:
        self.explored[state.robot_id] = state.explored_frac

    def _on_coverage(self, cov: Coverage, _key: str) -> None:
        self.samples[cov.cam_id] = cov.samples
        self.err_est[cov.cam_id] = cov.err_est_m_median

    def _on_detections(self, det: Detections, _key: str) -> None:
        labels = self._labels.get(det.cam_id, {}).pop(det.stamp_ns, None)
        if labels is not None:
            self._score_pick(det.cam_id, labels, det)

    # ---------------------------------------------------------------------------------------- running
    def step(self) -> None:
        """Advance one physics step: the services' timers up to it, the robots' SIPs, the cameras' frames."""
        sim = self.sim
        sim.step(sim.physics_dt_s)
        t = sim.t_s
        now_ns = stamp_ns(t)
        for rid in self.robot_ids:
            x, y, th = sim.true_pose(rid)
            self.truth.history[rid].append((t, x, y, th))
            path = self.truth.path[rid]
            if not path or math.hypot(x - path[-1][0], y - path[-1][1]) > 0.05:
                path.append((x, y))
        self.hub.advance_to(now_ns)  # timers due since the last step act on the world as it is now
        self.devices.pump_streams()
        # A frame due within half a physics step of now shows the world as it is now; it is stamped with
        # its own capture time and delivered at that time.
        half_ns = int(sim.physics_dt_s * 5e8)
        frames = []
        for cid, fps in self.camera_fps.items():
            while (due := EPOCH_NS + round(self._frame_index[cid] * 1e9 / fps)) <= now_ns + half_ns:
                frames.append((due, cid))
                self._frame_index[cid] += 1
        renders = {}
        for due, cid in sorted(frames):
            render = renders.get(cid) or renders.setdefault(cid, sim.render(cid))
            if due > now_ns:
                self.hub.advance_to(due)
            labels = self._labels[cid]
            labels[due] = render.labels
            while len(labels) > 64:  # frames the camera's rate limit or the detector passed over
                labels.pop(next(iter(labels)))
            self.devices.push_frame(cid, render.image_bgr, due)
        self.hub.settle()
        if t >= self._next_coverage_s:
            self._next_coverage_s += COVERAGE_PERIOD_S
            for cid in self.camera_fps:
                frac = self.click_errors(cid, "default", every=COVERAGE_SUBSAMPLE)["coverage_frac"]
                self.truth.coverage[cid].append((t, frac))

    def run_for(self, seconds: float, progress: Progress | None = None) -> None:
        """Step for `seconds` of sim time."""
        end = self.sim.t_s + seconds
        while self.sim.t_s < end - 1e-9:
            self.step()
            if progress:
                progress.update(self.sim.t_s)

    def close(self) -> None:
        """Stop every service (their stop callbacks run) and remove the run's files."""
        self.hub.close()
        if getattr(self, "_tmp", None):
            shutil.rmtree(self._tmp, ignore_errors=True)

    # ---------------------------------------------------------------------------------------- targets
    def pick_targets(
        self, n: int, rng: np.random.Generator
    ) -> list[tuple[str, tuple[float, float], tuple[float, float]]]:
        """`n` random reachable floor points some camera sees: (camera, true pixel, ground point)."""
        chosen = []
        cams = list(self.camera_fps)
        tries = 0
        while len(chosen) < n and tries < 200 * max(n, 1):
            tries += 1
            cid = cams[int(rng.integers(len(cams)))]
            floor_px, floor_xy = self.floor[cid]
            if len(floor_xy) == 0:
                continue
            k = int(rng.integers(len(floor_xy)))
            xy = (float(floor_xy[k, 0]), float(floor_xy[k, 1]))
            if not self.sim.is_free(*xy) or not self.grid.is_traversable(np.array([xy]))[0]:
                continue
            chosen.append((cid, (float(floor_px[k, 0]), float(floor_px[k, 1])), xy))
        return chosen

    def intercept(
        self,
        robot_id: str,
        cam_id: str,
        pixel: tuple[float, float],
        ground: tuple[float, float],
        timeout_s: float,
        index: int,
    ) -> TargetResult:
        """Click `pixel` in `cam_id` for `robot_id` (a Target on the bus) and run until the navigator says the
        goal ended or `timeout_s` passes."""
        sx, sy, _ = self.sim.true_pose(robot_id)
        shortest = plan(self.grid, (sx, sy), ground)
        cruise = robot_model(next(r.model for r in self.world.robots if r.id == robot_id)).cruise_vel_mps
        shortest_s = (
            path_length_m(shortest) if shortest else math.hypot(ground[0] - sx, ground[1] - sy)
        ) / cruise
        target = Target(
            stamp_ns=stamp_ns(self.sim.t_s),
            target_id=f"t{index}",
            cam_id=cam_id,
            pixel=pixel,
            source=TargetSource.CLI,
            robot_id=robot_id,
        )
        heard = len(self.events)
        self.bus.put(self.bus.keys.target(cam_id), target, kind="command")
        t0 = self.sim.t_s
        outcome, reason = "timeout", f"not reached within {timeout_s:.0f} s"
        steps = converged = 0
        travelled_m, last = 0.0, (sx, sy)
        while self.sim.t_s - t0 < timeout_s:
            ended = [e for e in self.events[heard:] if e.target_id == target.target_id and e.kind in _FINAL]
            if ended:
                outcome, reason = _FINAL[ended[0].kind], ended[0].text
                break
            self.step()
            steps += 1
            pose = self.last_pose.get(robot_id)
            converged += int(pose is not None and pose.converged)
            here = self.sim.true_pose(robot_id)[:2]
            travelled_m += math.hypot(here[0] - last[0], here[1] - last[1])
            last = here
        elapsed = self.sim.t_s - t0
        x, y, _ = self.sim.true_pose(robot_id)
        covered, miss_px, seen_at = judge_arrival(self.sim, self._legend, robot_id, cam_id, pixel)
        first_goal = next(
            (
                e.ground
                for e in self.events[heard:]
                if e.target_id == target.target_id and e.kind == EventKind.GOAL_ACCEPTED and e.ground
            ),
            None,
        )
        return TargetResult(
            robot_id=robot_id,
            cam_id=cam_id,
            pixel=pixel,
            ground=ground,
            outcome=outcome,
            success=covered,
            final_dist_m=math.hypot(x - ground[0], y - ground[1]),
            time_s=elapsed,
            shortest_time_s=shortest_s,
            reason=reason,
            seen_at_pixel=seen_at,
            miss_px=miss_px,
            converged_frac=converged / steps if steps else 1.0,
            travelled_m=travelled_m,
            first_goal_err_m=None
            if first_goal is None
            else math.hypot(first_goal[0] - ground[0], first_goal[1] - ground[1]),
        )

    # ---------------------------------------------------------------------------------------- measuring
    def _visible_floor(self, cam_id: str) -> tuple[np.ndarray, np.ndarray]:
        """Ground points on free floor (grid of FLOOR_STEP_M) this camera sees, and their true pixels."""
        x0, y0, x1, y1 = self.prior.bounds()
        gx, gy = np.meshgrid(
            np.arange(x0 + FLOOR_STEP_M / 2, x1, FLOOR_STEP_M),
            np.arange(y0 + FLOOR_STEP_M / 2, y1, FLOOR_STEP_M),
        )
        xy = np.column_stack([gx.ravel(), gy.ravel()])
        xy = xy[self.prior.is_free(xy)]
        renderer = self.sim.renderer(cam_id)
        px = renderer.ground_to_pixel(xy)
        ok = np.isfinite(px).all(axis=1) & renderer.ground_visible(xy)
        spec = next(c for c in self.world.cameras if c.id == cam_id)
        ok &= (px[:, 0] >= 2) & (px[:, 0] <= spec.width - 3) & (px[:, 1] >= 2) & (px[:, 1] <= spec.height - 3)
        return px[ok], xy[ok]

    def click_errors(self, cam_id: str, method: str, every: int = 1) -> dict:
        """Ask the mapping store for every visible floor pixel (every `every`-th), one lookup each as a client
        asks: the error of the answers it knows (provisional points do not count) and the share it knows."""
        px, xy = self.floor[cam_id]
        px, xy = px[::every], xy[::every]
        key = self.bus.keys.lookup(cam_id)
        stamp = stamp_ns(self.sim.t_s)
        err = np.full(len(px), math.nan)
        for i, ((u, v), (gx, gy)) in enumerate(zip(px, xy, strict=True)):
            request = LookupRequest(
                stamp_ns=stamp,
                cam_id=cam_id,
                direction="pixel_to_ground",
                point=(float(u), float(v)),
                method=method,
            )
            reply = next(iter(self.bus.get(key, request, LookupReply)), None)
            if reply is not None and reply.known and reply.point is not None:
                err[i] = math.hypot(reply.point[0] - gx, reply.point[1] - gy)
        known = err[np.isfinite(err)]
        return {
            "coverage_frac": float(len(known) / len(err)) if len(err) else 0.0,
            "click_err_m_median": _q(known, 50),
            "click_err_m_p95": _q(known, 95),
            "errors": err,
        }

    def _truth_at(self, robot_id: str, t_s: float) -> tuple[float, float, float]:
        best = min(self.truth.history[robot_id], key=lambda h: abs(h[0] - t_s))
        return best[1], best[2], best[3]

    def _score_pick(self, cam_id: str, labels: np.ndarray, det: Detections) -> None:
        """Did the detector pick the robot, in frames where the robot is clearly visible?"""
        # Counting only the labels asked about: a full bincount of the frame cost 20x as much.
        person = bool(np.count_nonzero(labels >= 100) >= 150)
        ready = det.model_state != "learning"
        sightings = det.robots or ((det.robot,) if det.robot is not None else ())
        for s in sightings:
            if s.confident:  # what the mapping store would take: is it that robot?
                label = self._robot_label.get(s.robot_id or "", -1)
                on_it = label > 0 and nearest_label_pixel(labels, label, s.contact, within_px=4.0) <= 4.0
                self.truth.confident[cam_id][0] += 1
                self.truth.confident[cam_id][1] += int(not on_it)
        for rid, label in self._robot_label.items():
            if np.count_nonzero(labels == label) < 150:
                continue
            right = any(
                s.robot_id in (rid, None)
                and nearest_label_pixel(labels, label, s.contact, within_px=4.0) <= 4.0
                for s in sightings
            )
            tallies = [self.truth.picks]
            if person:
                tallies.append(self.truth.picks_with_person)
            if ready:
                tallies.append(self.truth.picks_ready)
                if person:
                    tallies.append(self.truth.picks_ready_with_person)
            for tally in tallies:
                tally[cam_id][0] += 1
                tally[cam_id][1] += int(right)


def nearest_label_pixel(
    labels: np.ndarray, label: int, near: tuple[float, float], within_px: float | None = None
) -> float:
    """Distance (px) from `near` to the closest pixel carrying `label`; inf if none (or none within
    `within_px`, which searches only the window around `near`)."""
    u0 = v0 = 0
    if within_px is not None:
        r = int(math.ceil(within_px))
        cu, cv = int(round(near[0])), int(round(near[1]))
        u0, v0 = max(cu - r, 0), max(cv - r, 0)
        labels = labels[v0 : max(cv + r + 1, 0), u0 : max(cu + r + 1, 0)]
    vs, us = np.nonzero(labels == label)
    if len(us) == 0:
        return math.inf
    d = float(np.min(np.hypot(us + u0 - near[0], vs + v0 - near[1])))
    return d if within_px is None or d <= within_px else math.inf


_FINAL = {
    EventKind.GOAL_REACHED: "reached",
    EventKind.GOAL_REJECTED: "rejected",
    EventKind.GOAL_ABORTED: "aborted",
}


def judge_arrival(
    sim: Simulation, legend: dict[int, str], robot_id: str, cam_id: str, pixel: tuple[float, float]
) -> tuple[bool, float, str]:
    """Whether the robot's body covers `pixel` in `cam_id`'s image now; how far its silhouette is from the
    pixel (0 when covered); what the camera shows at the pixel (`legend` name, or background)."""
    u, v = int(round(pixel[0])), int(round(pixel[1]))
    label = int(sim.render(cam_id).labels[v, u])
    # The published criterion is geometric: the robot's body covers the clicked pixel. A person or another
    # robot between the camera and the robot (people wait for a robot in their way; the other robots wander
    # on) hides it from view but does not undo the arrival, so the robot is judged in the same frame drawn
    # with its body alone (the renderer labels the robots it draws 1, 2, ...).
    body = [b for b in sim.robot_bodies() if b.robot_id == robot_id]
    alone = sim.renderer(cam_id).render(sim.t_s, body, {}, noise=False).labels
    covered = int(alone[v, u]) == 1
    return covered, 0.0 if covered else nearest_label_pixel(alone, 1, pixel), legend.get(label, "background")


def _q(values: np.ndarray | list[float], q: float) -> float | None:
    arr = np.asarray(values, dtype=np.float64)
    arr = arr[np.isfinite(arr)]
    return None if len(arr) == 0 else round(float(np.percentile(arr, q)), 4)


class Progress:
    """A one-line progress bar on stderr (sim seconds done of the total)."""

    def __init__(self, total_s: float, label: str, enabled: bool = True):
        self.total_s, self.label, self.enabled = max(total_s, 1e-9), label, enabled and sys.stderr.isatty()
        self._last = 0.0
        self._t0 = time.monotonic()

    def update(self, done_s: float) -> None:
        now = time.monotonic()
        if not self.enabled or now - self._last < 0.2:
            return
        self._last = now
        frac = min(1.0, done_s / self.total_s)
        bar = "#" * int(frac * 30)
        sys.stderr.write(
            f"\r{self.label} [{bar:<30}] {frac * 100:5.1f}%  sim {done_s:6.0f} s  wall {now - self._t0:5.0f} s"
        )
        sys.stderr.flush()

    def close(self) -> None:
        if self.enabled:
            sys.stderr.write("\n")


# -------------------------------------------------------------------------------------------- one run


def run_mission(
    world: str,
    seed: int,
    wander_minutes: float,
    targets: int,
    profile: str | None = None,
    camera_fps: float | None = None,
    target_timeout_s: float = 120.0,
    progress: bool = True,
    report: Path | None = None,
    log_level: str | None = None,
) -> dict:
    """Wander, then intercept `targets` targets; the metrics as a dict. `profile` (the localizer's) and
    `camera_fps` override what the manifest and the world say, and are reported. `log_level`: the
    services' (as this process's root logger's)."""
    if log_level is not None:
        logging.getLogger().setLevel(log_level.upper())
    wall0 = time.monotonic()
    mission = Mission(world, seed=seed, camera_fps=camera_fps, localizer_profile=profile)
    try:
        bar = Progress(wander_minutes * 60, f"{mission.world.name} seed {seed} wander", progress)
        mission.run_for(wander_minutes * 60, bar)
        bar.close()
        clicks = {
            cid: {
                "default": mission.click_errors(cid, "default"),
                "buckets": mission.click_errors(cid, "buckets"),
            }
            for cid in mission.camera_fps
        }
        rng = np.random.default_rng(seed + 12345)
        results: list[TargetResult] = []
        picked = mission.pick_targets(targets, rng)
        for i, (cid, pixel, ground) in enumerate(picked):
            rid = mission.robot_ids[i % len(mission.robot_ids)]
            results.append(mission.intercept(rid, cid, pixel, ground, target_timeout_s, i))
            if progress and sys.stderr.isatty():
                ok = sum(r.success for r in results)
                sys.stderr.write(
                    f"\r{mission.world.name} seed {seed} targets {i + 1}/{len(picked)} ({ok} covered)   "
                )
        if progress and sys.stderr.isatty():
            sys.stderr.write("\n")
        wall_s = time.monotonic() - wall0
        out = summarize(mission, clicks, results, wall_s)
        if report is not None:
            write_report(mission, clicks, results, report)
            out["report"] = str(report)
        return out
    finally:
        mission.close()


def summarize(mission: Mission, clicks: dict, results: list[TargetResult], wall_s: float) -> dict:
    """The run's metrics: overall figures plus per camera and per robot."""
    sim_s = mission.sim.t_s
    succ = [r.success for r in results]
    dists = [r.final_dist_m for r in results if r.outcome != "rejected"]
    ratios = [
        r.time_s / r.shortest_time_s for r in results if r.outcome == "reached" and r.shortest_time_s > 0
    ]
    first_goal = [r.first_goal_err_m for r in results if r.first_goal_err_m is not None]
    per_camera = {}
    for cid, c in clicks.items():
        picks, both = mission.truth.picks[cid], mission.truth.picks_with_person[cid]
        per_camera[cid] = {
            "coverage_frac": round(c["default"]["coverage_frac"], 4),
            "click_err_m_median": c["default"]["click_err_m_median"],
            "click_err_m_p95": c["default"]["click_err_m_p95"],
            "err_est_m": mission.err_est.get(cid),
            "click_err_buckets_m_median": c["buckets"]["click_err_m_median"],
            "click_err_buckets_m_p95": c["buckets"]["click_err_m_p95"],
            "coverage_buckets_frac": round(c["buckets"]["coverage_frac"], 4),
            "samples": mission.samples.get(cid, 0),
            "robot_pick_rate": _rate(picks),
            "robot_pick_rate_with_person": _rate(both),
            "robot_pick_rate_trained": _rate(mission.truth.picks_ready[cid]),
            "robot_pick_rate_trained_with_person": _rate(mission.truth.picks_ready_with_person[cid]),
            "confident_sightings": mission.truth.confident[cid][0],
            "confident_wrong_frac": _rate(mission.truth.confident[cid]),
            "frames_robot_visible": picks[0],
            "coverage_over_time": [(round(t, 1), round(f, 4)) for t, f in mission.truth.coverage[cid]],
            "targets": sum(r.cam_id == cid for r in results),
            "success_frac": _frac([r.success for r in results if r.cam_id == cid]),
        }
    per_robot = {}
    for rid in mission.robot_ids:
        mine = [r for r in results if r.robot_id == rid]
        per_robot[rid] = {
            "converged_at_s": mission.converged_at_s[rid],
            "track_err_m_median": _q(mission.truth.track_err_m[rid], 50),
            "track_err_m_p95": _q(mission.truth.track_err_m[rid], 95),
            "heading_err_deg_median": _q(np.degrees(mission.truth.heading_err_rad[rid]), 50),
            "stall_events": mission.stalls[rid],
            "explored_frac": round(mission.explored[rid], 4),
            "targets": len(mine),
            "success_frac": _frac([r.success for r in mine]),
            "outcomes": {
                o: sum(r.outcome == o for r in mine) for o in ("reached", "rejected", "aborted", "timeout")
            },
        }
    all_clicks = [c["default"]["errors"] for c in clicks.values()]
    all_buckets = [c["buckets"]["errors"] for c in clicks.values()]
    cat = np.concatenate(all_clicks) if all_clicks else np.array([])
    cat_b = np.concatenate(all_buckets) if all_buckets else np.array([])
    return {
        "world": mission.world.name,
        "seed": mission.seed,
        "targets": len(results),
        "success_frac": _frac(succ),
        "final_dist_m_median": _q(dists, 50),
        "final_dist_m_p95": _q(dists, 95),
        "time_ratio_median": _q(ratios, 50),
        "first_goal_err_m_median": _q(first_goal, 50),
        "first_goal_err_m_p95": _q(first_goal, 95),
        "coverage_frac": round(float(np.mean(np.isfinite(cat))), 4) if len(cat) else 0.0,
        "click_err_m_median": _q(cat, 50),
        "click_err_m_p95": _q(cat, 95),
        "click_err_buckets_m_median": _q(cat_b, 50),
        "click_err_buckets_m_p95": _q(cat_b, 95),
        "wall_s": round(wall_s, 2),
        "sim_s": round(sim_s, 1),
        "sim_over_wall": round(sim_s / wall_s, 2) if wall_s > 0 else None,
        "wiring": "adapters",
        "camera_fps": dict(mission.camera_fps),
        "services": {
            name: {
                "settings_digest": digest,
                "overrides": mission.overrides[name],
                "errors": mission.contexts[name].errors,
                "dropped": mission.contexts[name].dropped,
            }
            for name, digest in mission.digests.items()
        },
        "per_camera": per_camera,
        "per_robot": per_robot,
        "target_results": [
            {
                "robot": r.robot_id,
                "cam": r.cam_id,
                "outcome": r.outcome,
                "success": r.success,
                "final_dist_m": round(r.final_dist_m, 3),
                "time_s": round(r.time_s, 1),
                "shortest_time_s": round(r.shortest_time_s, 1),
                "reason": r.reason[:160],
                "seen_at_pixel": r.seen_at_pixel,
                "miss_px": round(r.miss_px, 1) if math.isfinite(r.miss_px) else None,
                "converged_frac": round(r.converged_frac, 3),
                "travelled_m": round(r.travelled_m, 2),
                "first_goal_err_m": None if r.first_goal_err_m is None else round(r.first_goal_err_m, 3),
            }
            for r in results
        ],
    }


def _frac(flags: list[bool]) -> float | None:
    return round(sum(flags) / len(flags), 4) if flags else None


# -------------------------------------------------------------------------------------------- report


def write_report(mission: Mission, clicks: dict, results: list[TargetResult], path: Path) -> None:
    """A PNG: coverage over time, click-error map per camera, robot paths and targets on the map."""
    panels = [_coverage_plot(mission)]
    for cid in mission.camera_fps:
        panels.append(_error_map(mission, cid, clicks[cid]["default"]["errors"]))
    panels.append(_map_panel(mission, results))
    h = max(p.shape[0] for p in panels)
    panels = [
        cv2.copyMakeBorder(p, 0, h - p.shape[0], 0, 10, cv2.BORDER_CONSTANT, value=(255, 255, 255))
        for p in panels
    ]
    path.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(path), np.hstack(panels))


def _coverage_plot(mission: Mission, w: int = 420, h: int = 320) -> np.ndarray:
    img = np.full((h, w, 3), 255, np.uint8)
    cv2.putText(
        img, "coverage of visible floor vs sim time", (10, 20), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (0, 0, 0), 1
    )
    x0, y0, x1, y1 = 40, 40, w - 20, h - 40
    cv2.rectangle(img, (x0, y0), (x1, y1), (0, 0, 0), 1)
    t_max = max(mission.sim.t_s, 1.0)
    colors = [(200, 100, 0), (0, 150, 0), (0, 0, 200), (150, 0, 150)]
    for i, (cid, series) in enumerate(mission.truth.coverage.items()):
        pts = [(int(x0 + (t / t_max) * (x1 - x0)), int(y1 - f * (y1 - y0))) for t, f in series]
        if len(pts) > 1:
            cv2.polylines(img, [np.array(pts, np.int32)], False, colors[i % 4], 2)
        cv2.putText(img, cid, (x0 + 5, y0 + 15 + 15 * i), cv2.FONT_HERSHEY_SIMPLEX, 0.45, colors[i % 4], 1)
    cv2.putText(img, f"0 .. {t_max:.0f} s", (x0, h - 15), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (0, 0, 0), 1)
    cv2.putText(img, "1.0", (5, y0 + 5), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (0, 0, 0), 1)
    return img


def _error_map(mission: Mission, cam_id: str, errors: np.ndarray) -> np.ndarray:
    render = mission.sim.render(cam_id)
    img = (render.image_bgr * 0.6).astype(np.uint8)
    px, _ = mission.floor[cam_id]
    for (u, v), e in zip(px, errors, strict=True):
        if not np.isfinite(e):
            color = (80, 80, 80)
        else:
            f = min(1.0, e / 0.15)  # green at 0, red at >= 15 cm
            color = (0, int(255 * (1 - f)), int(255 * f))
        cv2.circle(img, (int(u), int(v)), 2, color, -1)
    cv2.putText(
        img,
        f"{cam_id}: click error (green 0 .. red 15 cm, grey unknown)",
        (8, 18),
        cv2.FONT_HERSHEY_SIMPLEX,
        0.5,
        (255, 255, 255),
        1,
    )
    return img


def _map_panel(mission: Mission, results: list[TargetResult], scale: int = 60) -> np.ndarray:
    x0, y0, x1, y1 = mission.prior.bounds()
    w, h = int((x1 - x0) * scale) + 20, int((y1 - y0) * scale) + 40
    img = np.full((h, w, 3), 255, np.uint8)

    def p(x: float, y: float) -> tuple[int, int]:
        return int(10 + (x - x0) * scale), int(h - 10 - (y - y0) * scale)

    for ax, ay, bx, by in mission.prior.segments():
        cv2.line(img, p(ax, ay), p(bx, by), (0, 0, 0), 2)
    colors = [(200, 100, 0), (0, 120, 200)]
    for i, (_rid, path) in enumerate(mission.truth.path.items()):
        if len(path) > 1:
            cv2.polylines(img, [np.array([p(x, y) for x, y in path], np.int32)], False, colors[i % 2], 1)
    for r in results:
        cv2.circle(img, p(*r.ground), 5, (0, 170, 0) if r.success else (0, 0, 220), 2)
    cv2.putText(
        img,
        "robot paths; targets (green covered, red missed)",
        (10, 20),
        cv2.FONT_HERSHEY_SIMPLEX,
        0.45,
        (0, 0, 0),
        1,
    )
    return img


# -------------------------------------------------------------------------------------------- CLI


def main(argv: list[str]) -> int:
    """`intercept eval mission --world W [--seed S | --seeds N] [--wander-minutes M] [--targets N] [--json]`."""
    p = CommandParser(
        prog="intercept eval mission",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--world", default="paper", help="shipped world name or any world file (default paper)")
    p.add_argument("--seed", type=int, default=0, help="first seed (default 0)")
    p.add_argument(
        "--seeds", type=positive_int, default=1, help="number of seeds: seed, seed+1, ... (default 1)"
    )
    p.add_argument(
        "--wander-minutes", type=non_negative_float, default=5.0, help="sim minutes of wander (default 5)"
    )
    p.add_argument(
        "--targets", type=non_negative_int, default=30, help="targets after the wander (default 30)"
    )
    p.add_argument(
        "--profile",
        default=None,
        choices=list(PROFILES),
        help="localizer profile instead of the manifest's (default, paper)",
    )
    p.add_argument(
        "--camera-fps",
        type=positive_float,
        default=None,
        help="frames per second each camera delivers, instead of the world's (at most the world's)",
    )
    p.add_argument(
        "--target-timeout-s", type=positive_float, default=120.0, help="sim seconds allowed per target"
    )
    p.add_argument(
        "--report",
        type=Path,
        default=None,
        help="PNG report path (default reports/mission-<world>-s<seed>.png)",
    )
    p.add_argument("--no-report", action="store_true", help="write no PNG")
    p.add_argument(
        "--jobs",
        type=positive_int,
        default=1,
        help="seeds run in this many processes at once (default 1; lockstep only)",
    )
    p.add_argument(
        "--log-level",
        default="error",
        help="the services' log level (default error: their handler errors; warning adds dropped inputs)",
    )
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument(
        "--over-bus",
        action="store_true",
        help="every service as its own process on a zenoh router, in real time (wander minutes are wall minutes)",
    )
    args = p.parse_args(argv)
    logging.getLogger().setLevel(args.log_level.upper())
    if args.over_bus:
        from sim.evaluation.over_bus import run_over_bus

        runs = [
            run_over_bus(args.world, s, args.wander_minutes, args.targets, args.target_timeout_s)
            for s in range(args.seed, args.seed + args.seeds)
        ]
        out = runs[0] if len(runs) == 1 else aggregate(runs)
        print(json.dumps(out) if args.json else json.dumps(out, indent=2))
        return 0
    world_name = Path(args.world).stem if Path(args.world).suffix else args.world
    seeds = list(range(args.seed, args.seed + args.seeds))
    jobs = [
        (
            args.world,
            seed,
            args.wander_minutes,
            args.targets,
            args.profile,
            args.camera_fps,
            args.target_timeout_s,
            args.jobs <= 1,
            None
            if args.no_report
            else (args.report or Path("reports") / f"mission-{world_name}-s{seed}.png"),
            args.log_level,
        )
        for seed in seeds
    ]
    wall0 = time.monotonic()
    if args.jobs > 1:
        # Build (or load) the localizers' range tables once before the workers start, so they only read
        # the cache the localizer's settings name.
        Mission(args.world, seed=seeds[0], localizer_profile=args.profile).close()
    if args.jobs <= 1:
        runs = [run_mission(*job) for job in jobs]
    else:
        runs = []
        ctx = multiprocessing.get_context("spawn")
        with concurrent.futures.ProcessPoolExecutor(max_workers=args.jobs, mp_context=ctx) as pool:
            futures = {pool.submit(run_mission, *job): job[1] for job in jobs}
            for done in concurrent.futures.as_completed(futures):
                run = done.result()
                runs.append(run)
                print(
                    f"{world_name} seed {futures[done]}: success {run['success_frac']} "
                    f"({len(runs)}/{len(jobs)} seeds done)",
                    file=sys.stderr,
                )
        runs.sort(key=lambda r: r["seed"])
    if len(runs) > 1:
        agg = aggregate(runs)
        agg["elapsed_s"] = round(time.monotonic() - wall0, 2)
        agg["jobs"] = max(1, args.jobs)
        runs = [agg]
    out = runs[0] if len(runs) == 1 else aggregate(runs)
    print(json.dumps(out) if args.json else json.dumps(out, indent=2))
    return 0


def _rate(tally: list[int]) -> float | None:
    """[count, hits] → hits / count (None when nothing was counted)."""
    return round(tally[1] / tally[0], 4) if tally[0] else None


def worst_per_camera(runs: list[dict]) -> dict:
    """Per camera, its worst seed for each table figure: what an average over seeds hides."""
    out: dict[str, dict] = {}
    for name in ("click_err_m_median", "click_err_m_p95", "confident_wrong_frac"):
        for run in runs:
            for cid, cam in run["per_camera"].items():
                value = cam.get(name)
                worst = out.setdefault(cid, {}).get(name)
                if value is not None and (worst is None or value > worst["value"]):
                    out[cid][name] = {"value": value, "seed": run["seed"]}
    return out


def aggregate(runs: list[dict]) -> dict:
    """Several seeds: the headline figures pooled over runs, and each run's own."""
    succ = [t["success"] for r in runs for t in r["target_results"]]
    dists = [
        t["final_dist_m"]
        for r in runs
        for t in r["target_results"]
        if t["outcome"] != "rejected" and t["final_dist_m"] is not None
    ]
    first_goal = [
        t["first_goal_err_m"]
        for r in runs
        for t in r["target_results"]
        if t.get("first_goal_err_m") is not None
    ]
    return {
        "world": runs[0]["world"],
        "seeds": [r["seed"] for r in runs],
        "first_goal_err_m_median": _q(first_goal, 50),
        "first_goal_err_m_p95": _q(first_goal, 95),
        "worst_per_camera": worst_per_camera(runs),
        "targets": len(succ),
        "success_frac": _frac(succ),
        "final_dist_m_median": _q(dists, 50),
        "final_dist_m_p95": _q(dists, 95),
        "coverage_frac": _q([r.get("coverage_frac") for r in runs if r.get("coverage_frac") is not None], 50),
        "click_err_m_median": _q(
            [r["click_err_m_median"] for r in runs if r.get("click_err_m_median") is not None], 50
        ),
        "click_err_buckets_m_median": _q(
            [
                r["click_err_buckets_m_median"]
                for r in runs
                if r.get("click_err_buckets_m_median") is not None
            ],
            50,
        ),
        "wiring": runs[0].get("wiring"),
        "camera_fps": runs[0].get("camera_fps"),
        "wall_s": round(sum(r["wall_s"] for r in runs), 2),
        "sim_s": round(sum(r["sim_s"] for r in runs), 1),
        "sim_over_wall": round(sum(r["sim_s"] for r in runs) / max(sum(r["wall_s"] for r in runs), 1e-9), 2),
        "runs": runs,
    }
