"""`intercept eval localizer`: the localizer against simulator ground truth.

Each seed is one episode in the lockstep `sim.simulation.Simulation`: the robot is put at a random free pose,
the filter starts from a uniform belief, and the robot wanders (a simple reactive controller on its own front
sonars, written here; the real navigator is another part). Odometry and sonar reach the localizer as the
bridge would publish them: one Odometry and one Sonar message per 100 ms SIP, stamped with the SIP time,
carrying only the readings that are new. After `--kidnap-after` filter updates the robot is lifted to a free
pose at least 2 m away (odometry does not see it).

Figures (over all seeds):
- converged_within_30_frac: share of runs whose estimate is within 0.25 m and 0.25 rad of the truth at some
  update ≤ 30 and stays within it for the next 10 updates.
- track_err_m_median / _p95, heading_err_deg_median: every update after that point, until the kidnap.
- kidnap_recovery_updates_median: updates after the kidnap until the same criterion holds again (a run that
  never recovers counts as the window length + 1); kidnap_recovered_frac beside it.
- false_converged_frac_mean: per run, the share of updates before the kidnap with the converged flag set while
  the estimate is out of that tolerance, averaged; false_converged_after_kidnap_frac_mean likewise after it.
- converged_flag_updates_median: the update at which the flag first rose (never = null).
- localizer_cpu_ms_per_update: CPU time in the localizer's handlers (on_odometry + on_sonar) per update.
"""

from __future__ import annotations

import json
import math
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import asdict, dataclass, field

import numpy as np

from schemas.robot_model import robot_model
from services.localizer.localizer import Localizer
from services.localizer.particle_filter import PROFILES, FilterConfig, profile_config
from services.localizer.raycast import DEFAULT_CACHE_DIR
from services.runtime.errors import CommandParser, UserError, non_negative_int, positive_int
from sim.evaluation.stack import BridgePath

TOL_XY_M = 0.25
TOL_THETA_RAD = 0.25
HOLD_UPDATES = 10


@dataclass
class Episode:
    """One seed's record."""

    seed: int
    converged_at: int | None = None  # update index (1-based) the estimate first held the tolerance
    converged_flag_at: int | None = None  # update at which the localizer's own converged flag first rose
    track_err_m: list[float] = field(default_factory=list)
    heading_err_rad: list[float] = field(default_factory=list)
    kidnap_m: float = 0.0
    recovered_after: int | None = None
    updates: int = 0
    sonar_messages: int = 0
    false_converged_frac: float = 0.0  # share of converged-flag updates with the estimate out of tolerance
    false_converged_after_kidnap_frac: float = 0.0  # the same after the kidnap
    localizer_cpu_s: float = 0.0  # CPU time spent in the localizer's message handlers
    rival_takeovers: int = 0


def wander_command(ranges: dict[int, float], rng: np.random.Generator, state: dict) -> tuple[float, float]:
    """Reactive wander on the 8 front sonars: drive on, veer from the nearer side, turn away when blocked.

    A blocked robot (< 0.6 m ahead) turns in place, keeping the direction it chose (away from the nearer
    side) while blocked; if the view ahead opens to >= 0.9 m during the turn it turns on for 0.2-1 s more.
    """
    r = {i: ranges.get(i, 5.0) for i in range(8)}
    front = min(r[3], r[4], r[2] * 1.3, r[5] * 1.3)
    left, right = min(r[0], r[1], r[2]), min(r[5], r[6], r[7])
    if front < 0.6 or state.get("turn_s", 0.0) > 0:
        if "turn_dir" not in state:
            state["turn_dir"] = 1.0 if left > right else -1.0
        if front >= 0.9:
            state["turn_s"] = (
                state.get("turn_s", 0.0) - 0.1 if "turn_s" in state else float(rng.uniform(0.2, 1.0))
            )
            if state["turn_s"] <= 0:
                state.pop("turn_dir", None)
                state.pop("turn_s", None)
        return 0.0, 0.9 * state.get("turn_dir", 1.0)
    state.pop("turn_dir", None)
    state["bias"] = float(np.clip(state.get("bias", 0.0) + rng.normal(0, 0.05), -0.4, 0.4))
    omega = 0.8 * (min(left, 2.0) - min(right, 2.0)) / 2.0 + state["bias"]
    return min(0.4, 0.25 + 0.1 * front), float(np.clip(omega, -0.8, 0.8))


def _free_pose(sim, rng: np.random.Generator, robot_id: str, far_from=None, min_dist_m: float = 0.0):
    xmin, ymin, xmax, ymax = sim.world.load_prior_map().bounds()
    for _ in range(10_000):
        x, y = rng.uniform(xmin, xmax), rng.uniform(ymin, ymax)
        if far_from is not None and math.hypot(x - far_from[0], y - far_from[1]) < min_dist_m:
            continue
        if sim.is_free(x, y, robot_id) and sim.is_free(x, y) and _clearance_ok(sim, x, y):
            return x, y, float(rng.uniform(-math.pi, math.pi))
    raise RuntimeError("no free pose found in the world")


def _clearance_ok(sim, x: float, y: float) -> bool:
    from sim.geometry import point_clearance_m

    return point_clearance_m(x, y, sim.segments) >= 0.4


def _held(errors: list[tuple[float, float]], start: int) -> bool:
    window = errors[start : start + HOLD_UPDATES]
    return len(window) == HOLD_UPDATES and all(e <= TOL_XY_M and h <= TOL_THETA_RAD for e, h in window)


def run_episode(
    world: str, seed: int, config: FilterConfig, kidnap_after: int, window: int, cache_dir: str
) -> Episode:
    """One seed: uniform start, wander, kidnap after `kidnap_after` updates, `window` updates after it."""
    from sim.simulation import Simulation

    sim = Simulation(world, seed=seed)
    robot_id = sim.robot_ids[0]
    spec = sim.robot(robot_id).spec
    model = robot_model(spec.model)
    rng = np.random.default_rng([seed, 7])
    sim.robot(robot_id).set_true_pose(*_free_pose(sim, rng, robot_id))
    loc = Localizer(sim.world.load_prior_map(), model, config, robot_id, seed=seed, cache_dir=cache_dir)
    ep = Episode(seed=seed)
    errors: list[tuple[float, float]] = []
    flags: list[bool] = []
    kidnapped_at: int | None = None
    bridge = BridgePath(robot_id, model)
    state: dict = {}
    stuck_s = 0.0
    while len(errors) < kidnap_after + window and sim.t_s < 3600:
        sim.step(0.1)
        for odom, sonar in bridge.messages(sim):
            cpu0 = time.process_time()
            loc.on_odometry(odom)
            est = None if sonar is None else loc.on_sonar(sonar)[0]
            ep.localizer_cpu_s += time.process_time() - cpu0
            if est is None:
                continue
            tx, ty, tth = sim.true_pose(robot_id)
            err = math.hypot(est.x_m - tx, est.y_m - ty)
            herr = abs(math.remainder(est.theta_rad - tth, 2 * math.pi))
            errors.append((err, herr))
            flags.append(est.converged)
            if est.converged and ep.converged_flag_at is None:
                ep.converged_flag_at = len(errors)
            if kidnapped_at is None and len(errors) == kidnap_after:
                pose = _free_pose(sim, rng, robot_id, far_from=(tx, ty), min_dist_m=2.0)
                ep.kidnap_m = math.hypot(pose[0] - tx, pose[1] - ty)
                sim.robot(robot_id).set_true_pose(*pose)
                kidnapped_at = len(errors)
        snap_stalled = sim.robot(robot_id).stalled
        stuck_s = stuck_s + 0.1 if snap_stalled else 0.0
        if stuck_s > 0.5:
            sim.set_command(robot_id, -0.15, 0.8)
            continue
        sim.set_command(robot_id, *wander_command(sim.sonar(robot_id), rng, state))
    before = errors[:kidnap_after]
    ep.converged_at = next((i + 1 for i in range(len(before)) if _held(before, i)), None)
    if ep.converged_at is not None:
        tail = before[ep.converged_at - 1 :]
        ep.track_err_m = [e for e, _ in tail]
        ep.heading_err_rad = [h for _, h in tail]
    after = errors[kidnap_after:]
    ep.recovered_after = next((i + 1 for i in range(len(after)) if _held(after, i)), None)
    conv = [e for e, f in zip(before, flags[:kidnap_after], strict=False) if f]
    ep.false_converged_frac = (
        float(np.mean([not (e <= TOL_XY_M and h <= TOL_THETA_RAD) for e, h in conv])) if conv else 0.0
    )
    conv_after = [e for e, f in zip(after, flags[kidnap_after:], strict=False) if f]
    ep.false_converged_after_kidnap_frac = (
        float(np.mean([not (e <= TOL_XY_M and h <= TOL_THETA_RAD) for e, h in conv_after]))
        if conv_after
        else 0.0
    )
    ep.updates = loc.stats.updates
    ep.sonar_messages = loc.stats.sonar_messages
    ep.rival_takeovers = loc.stats.rival_takeovers
    return ep


def summarize(episodes: list[Episode], window: int) -> dict:
    """The acceptance figures over episodes."""
    conv = [e.converged_at for e in episodes]
    track = np.concatenate([e.track_err_m for e in episodes if e.track_err_m] or [np.array([])])
    heading = np.concatenate([e.heading_err_rad for e in episodes if e.heading_err_rad] or [np.array([])])
    recov = [e.recovered_after if e.recovered_after is not None else window + 1 for e in episodes]

    def stat(values: np.ndarray, q: float) -> float | None:
        return round(float(np.percentile(values, q)), 4) if len(values) else None

    def finite(value: float) -> float | None:  # JSON has no infinity: "never" is null
        return value if math.isfinite(value) else None

    return {
        "runs": len(episodes),
        "converged_within_30_frac": round(float(np.mean([c is not None and c <= 30 for c in conv])), 3),
        "converged_updates_median": finite(
            float(np.median([c if c is not None else math.inf for c in conv]))
        ),
        "converged_flag_updates_median": finite(
            float(np.median([e.converged_flag_at or math.inf for e in episodes]))
        ),
        "track_err_m_median": stat(track, 50),
        "track_err_m_p95": stat(track, 95),
        "heading_err_deg_median": None if not len(heading) else round(math.degrees(np.median(heading)), 2),
        "kidnap_recovery_updates_median": float(np.median(recov)),
        "kidnap_recovered_frac": round(float(np.mean([e.recovered_after is not None for e in episodes])), 3),
        "kidnap_m_median": round(float(np.median([e.kidnap_m for e in episodes])), 2),
        "false_converged_frac_mean": round(float(np.mean([e.false_converged_frac for e in episodes])), 4),
        "false_converged_after_kidnap_frac_mean": round(
            float(np.mean([e.false_converged_after_kidnap_frac for e in episodes])), 4
        ),
        "localizer_cpu_ms_per_update": round(
            1000 * sum(e.localizer_cpu_s for e in episodes) / max(1, sum(e.updates for e in episodes)), 3
        ),
        "sonar_messages_per_update": round(
            sum(e.sonar_messages for e in episodes) / max(1, sum(e.updates for e in episodes)), 2
        ),
    }


def _run(args: tuple) -> Episode:
    return run_episode(*args)


def parse_overrides(items: list[str]) -> dict[str, object]:
    """`key=value` pairs (values parsed as JSON where they parse, else kept as strings)."""
    out: dict[str, object] = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep:
            raise ValueError(f"--set expects key=value, got {item!r}")
        try:
            out[key] = json.loads(value)
        except json.JSONDecodeError:
            out[key] = value
    return out


def main(argv: list[str]) -> int:
    """Entry point of `intercept eval localizer`."""
    ap = CommandParser(prog="intercept eval localizer", description=__doc__.split("\n")[0])
    ap.add_argument("--world", default="paper", help="simulator world (paper, office, hall)")
    ap.add_argument("--seeds", type=positive_int, default=20)
    ap.add_argument("--first-seed", type=non_negative_int, default=0)
    ap.add_argument("--profile", default="default", choices=list(PROFILES), help="paper or default")
    ap.add_argument(
        "--set", action="append", default=[], metavar="KEY=VALUE", help="override a FilterConfig field"
    )
    ap.add_argument("--kidnap-after", type=positive_int, default=120, help="filter updates before the kidnap")
    ap.add_argument("--window", type=positive_int, default=120, help="filter updates after the kidnap")
    ap.add_argument("--workers", type=positive_int, default=2)
    ap.add_argument("--cache-dir", default=DEFAULT_CACHE_DIR, help="range-table cache")
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    ap.add_argument("--episodes", action="store_true", help="include per-seed records")
    args = ap.parse_args(argv)
    try:
        config = profile_config(args.profile, **parse_overrides(args.set))
    except (ValueError, TypeError) as exc:  # not key=value, or no such FilterConfig field
        raise UserError(f"--set {' '.join(args.set)}: {exc}") from None
    from sim.world import load_world

    world = load_world(args.world)
    # Build (or load) the range table once before the workers start, so they only read the cache.
    Localizer(world.load_prior_map(), robot_model(world.robots[0].model), config, cache_dir=args.cache_dir)
    jobs = [
        (args.world, s, config, args.kidnap_after, args.window, args.cache_dir)
        for s in range(args.first_seed, args.first_seed + args.seeds)
    ]
    if args.workers > 1:
        with ProcessPoolExecutor(args.workers) as pool:
            episodes = list(pool.map(_run, jobs))
    else:
        episodes = [_run(j) for j in jobs]
    result = {
        "world": args.world,
        "profile": args.profile,
        "overrides": parse_overrides(args.set),
        **summarize(episodes, args.window),
        "peer": "simulator ground truth (sim.simulation.Simulation), reactive wander driver",
    }
    if args.episodes:
        result["episodes"] = [
            {k: v for k, v in asdict(e).items() if k not in ("track_err_m", "heading_err_rad")}
            for e in episodes
        ]
    if args.json:
        print(json.dumps(result))
    else:
        for k, v in result.items():
            print(f"{k}: {v}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
