"""`intercept bench localizer`: filter updates per second (table vs exact ray casting) and the table's size.

The map is a 10 × 10 m room with interior walls and furniture (BENCH_MAP). Readings are the exact ray-cast
ranges of the 8 front sonars from a fixed true pose, so the cloud goes from uniform to concentrated during a
run, as in use. One update = drift + update + estimate + resample + diffuse (`ParticleFilter.step`).
Rates: the named figures are 1 / the median wall-clock time of one update over `--repeats` runs; the
`*_per_cpu_s` figures are the best run's updates per CPU second of this process (what one free core does
when the machine is shared and busy).
The default profile fires all 16 sonars per update (16 rays per particle instead of 8).
"""

from __future__ import annotations

import json
import sys
import tempfile
import time

import numpy as np

from schemas.prior_map import PriorMap
from schemas.robot_model import robot_model
from services.localizer.freespace import FreeSpace
from services.localizer.localizer import make_caster
from services.localizer.particle_filter import ParticleFilter, profile_config
from services.localizer.raycast import ExactCaster, TableCaster
from services.runtime.errors import CommandParser, positive_int

BENCH_MAP = PriorMap(
    name="bench-10x10",
    outline=((0, 0), (10, 0), (10, 10), (0, 10)),
    walls=(((3, 0), (3, 4)), ((6, 10), (6, 6), (8.5, 6)), ((0, 7), (2, 7))),
    obstacles=(
        ((4, 7), (5, 7), (5, 8), (4, 8)),
        ((7, 2), (8.5, 2), (8.5, 3), (7, 3)),
        ((1, 4.5), (2, 4.5), (1.5, 5.5)),
        ((5, 3.5), (5.4, 3.5), (5.4, 3.9), (5, 3.9)),
    ),
)
TRUE_POSE = np.array([[4.2, 5.1, 0.6]])


def updates_per_s(
    profile: str, caster: str, n: int, updates: int, repeats: int, cache_dir: str
) -> tuple[float, float]:
    """Rates of `repeats` runs of `updates` filter cycles with n particles: (per wall s, per CPU s)."""
    robot = robot_model("p3dx")
    config = profile_config(profile, caster=caster, n_particles=n)
    ray_caster = make_caster(BENCH_MAP, robot, config, cache_dir)
    free = FreeSpace(BENCH_MAP, clearance_m=config.free_clearance_m)
    sonars = robot.front_sonars() if config.sonar_set == "front" else robot.sonars
    mounts = np.array([(s.x_m, s.y_m, s.heading_rad) for s in sonars])
    walls: list[float] = []
    best_cpu = 0.0
    for r in range(repeats):
        pf = ParticleFilter(config, free, ray_caster, np.random.default_rng(r))
        ranges = pf.expected_ranges(TRUE_POSE, mounts)[0]
        pf.step((0.0, 0.0, 0.0), mounts, ranges)  # warm-up
        c0 = time.process_time()
        for _ in range(updates):
            t0 = time.perf_counter()
            pf.step((0.02, 0.0, 0.01), mounts, ranges)
            walls.append(time.perf_counter() - t0)
        best_cpu = max(best_cpu, updates / max(time.process_time() - c0, 1e-9))
    best_wall = 1.0 / float(np.median(walls))
    return best_wall, best_cpu


def run(repeats: int = 3, cache_dir: str | None = None) -> dict:
    """All bench figures."""
    robot = robot_model("p3dx")
    with tempfile.TemporaryDirectory() as tmp:
        cache = cache_dir or tmp
        t0 = time.perf_counter()
        table = TableCaster(
            BENCH_MAP.segments(), BENCH_MAP.bounds(), robot.sonar_max_range_m, cache_dir=cache
        )
        build_s = time.perf_counter() - t0  # a build with the default temporary cache, else maybe a load
        cone_cfg = profile_config("default")
        rng = np.random.default_rng(0)
        xy = FreeSpace(BENCH_MAP).sample(rng, 20_000)
        exact = ExactCaster(BENCH_MAP.segments(), robot.sonar_max_range_m)
        err = np.abs(table.cast(xy[:, 0], xy[:, 1], xy[:, 2]) - exact.cast(xy[:, 0], xy[:, 1], xy[:, 2]))
        figures = {
            "n1000_table": ("paper", "table", 1000, 200),
            "n1000_exact": ("paper", "exact", 1000, 60),
            "n100000_table": ("paper", "table", 100_000, 5),
            "default_profile_n1000_table": ("default", "table", 1000, 200),
            "default_profile_n3000_table": ("default", "table", 3000, 100),
        }
        result: dict[str, object] = {}
        for name, (profile, kind, n, updates) in figures.items():
            wall, cpu = updates_per_s(profile, kind, n, updates, repeats, cache)
            result[f"{name}_updates_per_s"] = round(wall, 1)
            result[f"{name}_updates_per_cpu_s"] = round(cpu, 1)
        return {
            **result,
            "table_mb": round(table.nbytes / 1e6, 2),
            "table_build_s": round(build_s, 2),
            "table_grid": f"{table.spec.nx}x{table.spec.ny}x{table.spec.n_theta} uint16 mm "
            f"({table.spec.res_m} m, {360 / table.spec.n_theta:.2f} deg)",
            "table_vs_exact_err_m_median": round(float(np.median(err)), 4),
            "table_vs_exact_err_m_p95": round(float(np.percentile(err, 95)), 4),
            "map_segments": int(len(BENCH_MAP.segments())),
            "default_profile_cone": cone_cfg.sonar_cone,
            "peer": "ExactCaster (vectorized ray-segment intersection) on the same 10 x 10 m map",
        }


def main(argv: list[str]) -> int:
    """Entry point of `intercept bench localizer`."""
    ap = CommandParser(prog="intercept bench localizer", description=__doc__.split("\n")[0])
    ap.add_argument(
        "--repeats", type=positive_int, default=3, help="timed runs per figure; the best is reported"
    )
    ap.add_argument("--cache-dir", default=None, help="range-table cache (default: a temporary directory)")
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    args = ap.parse_args(argv)
    result = run(args.repeats, args.cache_dir)
    if args.json:
        print(json.dumps(result))
    else:
        for k, v in result.items():
            print(f"{k}: {v}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
