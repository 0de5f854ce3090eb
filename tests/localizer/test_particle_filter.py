"""The filter's steps, one at a time, on a small synthetic room."""

from __future__ import annotations

import math

import numpy as np
import pytest

from schemas.robot_model import robot_model
from services.localizer.freespace import FreeSpace
from services.localizer.particle_filter import ParticleFilter, gaussian_kernel_lut, profile_config, wrap
from services.localizer.raycast import ExactCaster
from tests.localizer.synthetic import ROOM

ROBOT = robot_model("p3dx")
MOUNTS = np.array([(s.x_m, s.y_m, s.heading_rad) for s in ROBOT.front_sonars()])
FREE = FreeSpace(ROOM, res_m=0.05)
CASTER = ExactCaster(ROOM.segments(), ROBOT.sonar_max_range_m)


def make_filter(profile: str = "paper", seed: int = 0, **overrides) -> ParticleFilter:
    return ParticleFilter(
        profile_config(profile, caster="exact", **overrides), FREE, CASTER, np.random.default_rng(seed)
    )


def test_uniform_initial_belief_covers_free_space_only():
    pf = make_filter(n_particles=5000)
    assert FREE.contains(pf.particles[:, 0], pf.particles[:, 1]).all()
    assert np.ptp(pf.particles[:, 0]) > 6.5 and np.ptp(pf.particles[:, 1]) > 4.5
    assert abs(np.mean(np.cos(pf.particles[:, 2]))) < 0.05


def test_drift_moves_each_particle_by_the_odometry_delta_in_its_own_frame():
    pf = make_filter(drift_noise_trans_per_m=0, drift_noise_rot_per_rad=0, drift_noise_rot_per_m=0)
    pf.particles = np.array([[1.0, 1.0, 0.0], [2.0, 2.0, math.pi / 2]])
    pf.weights = np.array([0.5, 0.5])
    pf.drift(0.5, 0.1, 0.2)
    np.testing.assert_allclose(pf.particles[0], [1.5, 1.1, 0.2], atol=1e-6)
    np.testing.assert_allclose(pf.particles[1], [1.9, 2.5, math.pi / 2 + 0.2], atol=1e-6)


def test_kernel_lut_is_a_gaussian_of_the_range_difference():
    lut = gaussian_kernel_lut(0.1, 0.001, 1.0)
    assert lut[0] == 1.0 and len(lut) == 1001
    assert abs(lut[100] - math.exp(-0.5)) < 1e-9


@pytest.mark.parametrize("profile", ["paper", "default"])
def test_update_weights_the_true_pose_above_poses_a_little_off(profile):
    pf = make_filter(profile)
    true = np.array([[2.0, 1.5, 0.3]])
    ranges = pf.expected_ranges(true, MOUNTS)[0]
    pf.particles = np.array([[2.0, 1.5, 0.3], [2.3, 1.5, 0.3], [2.0, 1.5, 0.6], [6.0, 4.5, 2.0]])
    pf.weights = np.full(4, 0.25)
    pf.update(MOUNTS, ranges)
    assert int(np.argmax(pf.weights)) == 0
    assert pf.weights[0] > (1.2 if profile == "paper" else 3) * pf.weights[1:].max()  # a sum is gentler


def test_paper_score_is_the_sum_of_per_beam_kernels():
    pf = make_filter("paper", kernel_sigma_m=0.1)
    pose = np.array([[2.0, 1.5, 0.3]])
    expected = pf.expected_ranges(pose, MOUNTS)[0]
    measured = expected.copy()
    measured[:3] += 0.1  # three beams one sigma off, five exact
    diff_mm = np.abs(np.rint((measured - expected) * 1000)).astype(np.int32)[None]
    score, _ = pf._kernel_sum(diff_mm)
    assert abs(score[0] - (5 + 3 * math.exp(-0.5))) < 0.01


def test_paper_resampling_redistributes_four_percent_uniformly():
    pf = make_filter("paper", n_particles=2000, diffuse_sigma_xy_m=0.0, diffuse_sigma_theta_rad=0.0)
    pf.particles[:] = [2.0, 1.5, 0.3]
    pf.particles[0] = [5.0, 4.0, 0.0]
    pf.weights = np.zeros(pf.n)
    pf.weights[1:] = 1.0 / (pf.n - 1)
    pf.resample()
    far = np.hypot(pf.particles[:, 0] - 2.0, pf.particles[:, 1] - 1.5) > 0.01
    assert far.sum() == 80  # 4 % of 2000, none of them copies of the zero-weight particle
    assert not np.any(np.all(pf.particles == [5.0, 4.0, 0.0], axis=1))


def test_systematic_resampling_copies_particles_in_proportion_to_weight():
    pf = make_filter("paper", resampler="systematic", random_frac=0.0, n_particles=1000)
    pf.particles = np.array([[1.0, 1.0, 0.0], [2.0, 1.0, 0.0], [3.0, 1.0, 0.0], [4.0, 1.0, 0.0]])
    pf.weights = np.array([0.1, 0.2, 0.3, 0.4])
    pf.resample()
    counts = [int(np.sum(pf.particles[:, 0] == x)) for x in (1.0, 2.0, 3.0, 4.0)]
    assert counts == [100, 200, 300, 400]


def test_kld_sampling_uses_few_particles_for_a_tight_belief_and_many_for_a_wide_one():
    pf = make_filter("default", kld=True, n_particles=5000, kld_n_min=100)
    wide = pf._kld_count()
    pf.particles = np.column_stack([np.full(pf.n, 2.0), np.full(pf.n, 1.5), np.zeros(pf.n)])
    pf.particles += pf.rng.normal(0, 0.05, pf.particles.shape)
    tight = pf._kld_count()
    assert wide == 5000
    assert tight < 500


def test_augmented_recovery_injects_particles_when_the_fit_drops_suddenly():
    pf = make_filter("default", n_particles=1000)
    for _ in range(30):
        pf.last_beam_likelihood = 1.0
        assert pf._n_random(1000) == 0
    pf.last_beam_likelihood = 0.05
    assert pf._n_random(1000) > 50


def test_estimate_is_the_weighted_mean_of_particles_near_the_most_probable():
    pf = make_filter("paper", estimate_radius_m=0.5)
    pf.particles = np.array([[2.0, 1.0, 0.1], [2.2, 1.0, -0.1], [5.0, 4.0, 3.0]])
    pf.weights = np.array([0.5, 0.3, 0.2])
    est = pf.estimate()
    assert abs(est.x_m - (2.0 * 0.5 + 2.2 * 0.3) / 0.8) < 1e-9
    assert abs(est.y_m - 1.0) < 1e-9
    assert (
        abs(est.theta_rad - math.atan2(0.5 * math.sin(0.1) - 0.3 * math.sin(0.1), 0.8 * math.cos(0.1))) < 1e-9
    )
    assert abs(est.mass - 0.8) < 1e-9
    assert est.covariance[0, 0] > 0 and est.covariance.shape == (3, 3)


def test_heaviest_cell_estimate_is_not_pulled_to_one_lucky_particle():
    """A crowd of moderately weighted particles is the mode, not the single best one far from it."""
    rng = np.random.default_rng(3)
    crowd = np.column_stack(
        [rng.normal(2.0, 0.05, 200), rng.normal(1.5, 0.05, 200), rng.normal(0, 0.02, 200)]
    )
    particles = np.vstack([crowd, [[6.0, 4.5, 1.0]]])
    weights = np.r_[np.full(200, 0.9 / 200), 0.1]
    for centre, near in (("best_particle", (6.0, 4.5)), ("heaviest_cell", (2.0, 1.5))):
        pf = make_filter("paper", estimate_centre=centre)
        pf.particles, pf.weights = particles.copy(), weights.copy()
        est = pf.estimate()
        assert math.hypot(est.x_m - near[0], est.y_m - near[1]) < 0.1, centre
    assert est.mass > 0.85


def test_estimate_heading_averages_across_the_wrap_at_pi():
    pf = make_filter("paper")
    pf.particles = np.array([[2.0, 1.0, math.pi - 0.05], [2.0, 1.0, -math.pi + 0.05]])
    pf.weights = np.array([0.5, 0.5])
    est = pf.estimate()
    assert abs(abs(est.theta_rad) - math.pi) < 1e-6
    assert est.covariance[2, 2] < 0.01


def test_wrap_maps_angles_into_minus_pi_to_pi():
    a = np.array([0.0, 3 * math.pi, -3 * math.pi + 0.1, 7.0])
    w = wrap(a)
    assert np.all(w >= -math.pi) and np.all(w < math.pi)
    np.testing.assert_allclose(np.cos(w), np.cos(a), atol=1e-12)


def test_unknown_profile_is_refused_with_the_known_names():
    with pytest.raises(ValueError, match="paper"):
        profile_config("nope")
