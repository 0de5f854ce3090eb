"""Ray casting: exact intersections, the specular cut-off, the cone, and the cached range table."""

from __future__ import annotations

import math

import numpy as np

from services.localizer.raycast import ExactCaster, TableCaster, cast_rays
from tests.localizer.synthetic import ROOM

SQUARE = np.array([[0, 0, 4, 0], [4, 0, 4, 4], [4, 4, 0, 4], [0, 4, 0, 0]], dtype=np.float64)


def test_exact_caster_returns_distance_to_the_first_wall_along_each_ray():
    x = np.array([1.0, 1.0, 1.0, 2.0])
    y = np.array([1.0, 1.0, 1.0, 2.0])
    th = np.array([0.0, math.pi / 2, math.pi, math.pi / 4])
    r = cast_rays(SQUARE, x, y, th, max_range_m=10.0)
    np.testing.assert_allclose(r, [3.0, 3.0, 1.0, 2 * math.sqrt(2)], atol=1e-4)


def test_exact_caster_clips_ranges_at_the_sonar_maximum():
    r = cast_rays(SQUARE, np.array([0.5]), np.array([2.0]), np.array([0.0]), max_range_m=2.0)
    assert r[0] == 2.0


def test_exact_caster_ignores_walls_behind_the_ray_and_short_segments_beside_it():
    segs = np.vstack([SQUARE, [[2.0, 3.0, 2.0, 3.5]]])  # a stub the ray passes below
    r = cast_rays(segs, np.array([1.0]), np.array([2.0]), np.array([0.0]), max_range_m=10.0)
    assert abs(r[0] - 3.0) < 1e-4


def test_oblique_wall_beyond_the_incidence_limit_reads_max_range():
    x, y = np.array([1.0, 0.5]), np.array([1.0, 0.5])
    th = np.array([0.0, -math.radians(10)])  # head-on, and meeting the south wall at 80 deg from its normal
    r = cast_rays(SQUARE, x, y, th, 10.0, max_incidence_rad=math.radians(50))
    assert abs(r[0] - 3.0) < 1e-4
    assert r[1] == 10.0
    plain = cast_rays(SQUARE, x, y, th, 10.0)
    assert abs(plain[1] - 0.5 / math.sin(math.radians(10))) < 1e-3


def test_cone_caster_reads_the_nearest_wall_anywhere_in_the_beam():
    segs = np.vstack([SQUARE, [[2.0, 1.15, 2.0, 1.5]]])  # a post just off the beam axis
    single = ExactCaster(segs, 10.0)
    cone = ExactCaster(segs, 10.0, cone_rad=math.radians(25), cone_rays=9)
    x, y, th = np.array([1.0]), np.array([1.0]), np.array([0.0])
    assert abs(single.cast(x, y, th)[0] - 3.0) < 1e-4
    nearest_ray_rad = math.radians(12.5) * 3 / 4  # the first of the 9 rays (3.125 deg apart) on the post
    assert abs(cone.cast(x, y, th)[0] - 1.0 / math.cos(nearest_ray_rad)) < 1e-3


def test_range_table_agrees_with_exact_casting_to_grid_precision(tmp_path):
    segs = ROOM.segments()
    table = TableCaster(segs, ROOM.bounds(), 4.335, res_m=0.1, n_theta=128, cache_dir=tmp_path)
    exact = ExactCaster(segs, 4.335)
    rng = np.random.default_rng(1)
    x, y, th = rng.uniform(0.3, 7.7, 3000), rng.uniform(0.3, 5.7, 3000), rng.uniform(-math.pi, math.pi, 3000)
    err = np.abs(table.cast(x, y, th) - exact.cast(x, y, th))
    assert np.median(err) < 0.05
    assert np.mean(err < 0.2) > 0.85


def test_range_table_is_built_once_per_map_and_resolution_and_reused_from_disk(tmp_path):
    segs = ROOM.segments()
    TableCaster(segs, ROOM.bounds(), 4.335, res_m=0.1, n_theta=64, cache_dir=tmp_path)
    files = list(tmp_path.glob("raytable-*.npy"))
    assert len(files) == 1
    stamp = files[0].stat().st_mtime_ns
    again = TableCaster(segs, ROOM.bounds(), 4.335, res_m=0.1, n_theta=64, cache_dir=tmp_path)
    assert files[0].stat().st_mtime_ns == stamp  # loaded, not rebuilt
    assert again.table.shape == (again.spec.nx, again.spec.ny, 64)
    TableCaster(segs, ROOM.bounds(), 4.335, res_m=0.2, n_theta=64, cache_dir=tmp_path)
    moved = segs.copy()
    moved[0, 0] += 0.5
    TableCaster(moved, ROOM.bounds(), 4.335, res_m=0.1, n_theta=64, cache_dir=tmp_path)
    assert len(list(tmp_path.glob("raytable-*.npy"))) == 3


def test_damaged_cache_file_is_rebuilt(tmp_path):
    segs = ROOM.segments()
    TableCaster(segs, ROOM.bounds(), 4.335, res_m=0.2, n_theta=32, cache_dir=tmp_path)
    (path,) = tmp_path.glob("raytable-*.npy")
    path.write_bytes(b"not a table")
    table = TableCaster(segs, ROOM.bounds(), 4.335, res_m=0.2, n_theta=32, cache_dir=tmp_path)
    assert table.table.max() > 0
