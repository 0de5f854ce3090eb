"""The other robots as round bodies in the sonar's view: ranges across the cone, checked against the simulator's."""

from __future__ import annotations

import math

import numpy as np
import pytest

from services.localizer.bodies import BodyCaster
from sim.geometry import ray_cast

CONE_RAD = math.radians(25)


def _simulator_ranges(poses, mounts, bodies, rays, max_range_m, max_incidence_rad):
    """The simulator's echo: nearest ray across the cone that returns (incidence within the limit)."""
    out = np.full((len(poses), len(mounts)), np.inf)
    offsets = np.linspace(-CONE_RAD / 2, CONE_RAD / 2, rays)
    for p, (x, y, th) in enumerate(poses):
        for b, (mx, my, mh) in enumerate(mounts):
            sx, sy = x + math.cos(th) * mx - math.sin(th) * my, y + math.sin(th) * mx + math.cos(th) * my
            ang = th + mh + offsets
            origins = np.tile([sx, sy], (rays, 1))
            dist, cos_inc = ray_cast(
                origins, np.column_stack([np.cos(ang), np.sin(ang)]), np.empty((0, 4)), bodies
            )
            ok = (cos_inc >= math.cos(max_incidence_rad)) & (dist <= max_range_m)
            out[p, b] = np.min(np.where(ok, dist, np.inf))
    return out


def test_body_ranges_match_the_simulators_echo_across_the_cone():
    rng = np.random.default_rng(3)
    poses = np.column_stack(
        [rng.uniform(0, 4, 60), rng.uniform(0, 4, 60), rng.uniform(-math.pi, math.pi, 60)]
    )
    mounts = np.array([[0.1, 0.1, 0.5], [0.14, 0.0, 0.0], [0.1, -0.1, -0.5], [-0.1, 0.0, math.pi]])
    bodies = np.array([[2.0, 2.0, 0.25], [3.5, 1.0, 0.25]])
    caster = BodyCaster(5.0, CONE_RAD, 7, 0.87)
    got = caster.cast_poses(poses, mounts, bodies)
    want = _simulator_ranges(poses, mounts, bodies, 7, 5.0, 0.87)
    assert np.isfinite(want).sum() >= 15  # the draw puts bodies in many cones
    np.testing.assert_array_equal(np.isfinite(got), np.isfinite(want))
    np.testing.assert_allclose(got[np.isfinite(got)], want[np.isfinite(want)], atol=1e-9)


def test_a_body_beyond_range_or_outside_the_cone_gives_no_echo():
    caster = BodyCaster(5.0, CONE_RAD, 7, None)
    pose = np.array([[0.0, 0.0, 0.0]])
    ahead = np.array([[0.0, 0.0, 0.0]])
    assert caster.cast_poses(pose, ahead, np.array([[2.0, 0.0, 0.25]]))[0, 0] == pytest.approx(1.75)
    assert caster.cast_poses(pose, ahead, np.array([[6.0, 0.0, 0.25]]))[0, 0] == np.inf
    assert caster.cast_poses(pose, ahead, np.array([[0.0, 2.0, 0.25]]))[0, 0] == np.inf
    assert caster.cast_poses_mm(pose, ahead, np.array([[0.0, 2.0, 0.25]]))[0, 0] == 5000
