"""The converged flag in a symmetric building: down while mirror poses explain the sonar alike, up after a
feature that only one of them has."""

from __future__ import annotations

import functools
import math

import numpy as np
import pytest

from schemas.prior_map import PriorMap
from schemas.robot_model import robot_model
from services.localizer.ambiguity import map_symmetries
from services.localizer.localizer import Localizer
from services.localizer.particle_filter import profile_config
from services.localizer.raycast import TableCaster
from tests.localizer.synthetic import SyntheticRobot

ROBOT = robot_model("p3dx")
# A 12 x 3 m corridor, the same under a half turn about its centre (6, 1.5) but for one box near the east
# end (x 10.8-11.4 on the south wall): a robot driving east from the west end cannot tell its pose from the
# half-turned one until its sonar reaches that box (5 m range: from x ≈ 5.8 on).
CORRIDOR = PriorMap(
    name="corridor",
    outline=((0, 0), (12, 0), (12, 3), (0, 3)),
    obstacles=(
        ((2, 0), (2.6, 0), (2.6, 0.5), (2, 0.5)),
        ((9.4, 2.5), (10, 2.5), (10, 3), (9.4, 3)),
        ((4, 2.5), (4.6, 2.5), (4.6, 3), (4, 3)),
        ((7.4, 0), (8, 0), (8, 0.5), (7.4, 0.5)),
        ((10.8, 0), (11.4, 0), (11.4, 0.6), (10.8, 0.6)),
    ),
)
FEATURE_SEEN_X_M = 10.8 - ROBOT.sonar_max_range_m


@pytest.fixture(scope="module")
def corridor_table(tmp_path_factory: pytest.TempPathFactory) -> TableCaster:
    return TableCaster(
        CORRIDOR.segments(),
        CORRIDOR.bounds(),
        ROBOT.sonar_max_range_m,
        res_m=0.05,
        n_theta=256,
        cache_dir=tmp_path_factory.mktemp("corridor"),
    )


@functools.cache
def drive_east(caster: TableCaster, seed: int, **overrides) -> tuple[tuple[float, float, bool], ...]:
    """Uniform start, then straight east along the corridor's centre line from x 1.2 to 10.2; per update
    (true x m, position error m, converged)."""
    config = profile_config(
        "default", n_particles=2000, sonar_cone=False, max_incidence_rad=None, sonar_cycle_s=None, **overrides
    )
    loc = Localizer(CORRIDOR, ROBOT, config, "r1", seed=seed, caster=caster)
    bot = SyntheticRobot(ROBOT, seed, start=(1.2, 1.5, 0.0), prior_map=CORRIDOR)
    out = []
    while bot.true[0] < 10.2:
        odom, sonar = bot.step(0.3, 0.0)
        loc.on_odometry(odom)
        est, _ = loc.on_sonar(sonar)
        if est is not None:
            out.append(
                (float(bot.true[0]), math.hypot(est.x_m - bot.true[0], est.y_m - bot.true[1]), est.converged)
            )
    return tuple(out)


def test_corridor_half_turn_is_found_among_the_map_symmetries():
    phi, tx, ty = map_symmetries(CORRIDOR.segments()).T
    half_turn = (np.abs(np.abs(phi) - math.pi) < 1e-6) & (np.abs(tx - 12) < 0.05) & (np.abs(ty - 3) < 0.05)
    assert half_turn.any()


@pytest.mark.parametrize("seed", [0, 1])
def test_localizer_does_not_claim_convergence_while_mirror_poses_look_alike(corridor_table, seed):
    track = drive_east(corridor_table, seed)
    before = [conv for x, _, conv in track if x < FEATURE_SEEN_X_M]
    assert len(before) > 50
    assert not any(before)


@pytest.mark.parametrize("seed", [0, 1])
def test_localizer_converges_on_the_right_pose_once_the_distinguishing_box_is_passed(corridor_table, seed):
    track = drive_east(corridor_table, seed)
    tail = track[-10:]
    assert all(conv for _, _, conv in tail)
    assert all(err < 0.25 for _, err, _ in tail)
    assert all(err < 0.25 for _, err, conv in track if conv)  # never converged on the mirror pose


def test_without_the_ambiguity_test_the_flag_rises_in_the_symmetric_part(corridor_table):
    """The case the test exists for: the plain confidence is high on a mirror pose too."""
    flags = [
        conv
        for seed in (0, 1)
        for x, _, conv in drive_east(corridor_table, seed, ambiguity_test=False)
        if x < FEATURE_SEEN_X_M
    ]
    assert any(flags)
