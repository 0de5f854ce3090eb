"""The localizer on message streams: convergence, tracking, kidnap, link loss, odometry resets, bad input."""

from __future__ import annotations

import math

import numpy as np
import pytest

from schemas.messages import EventKind, Odometry, PoseEstimate, Sonar
from schemas.robot_model import robot_model
from services.localizer.ambiguity import Verdict
from services.localizer.freespace import distance_to_segments
from services.localizer.localizer import Localizer
from services.localizer.particle_filter import profile_config
from services.localizer.raycast import TableCaster
from tests.localizer.synthetic import ROOM, SyntheticRobot

ROBOT = robot_model("p3dx")


@pytest.fixture(autouse=True)
def _table(room_table: TableCaster) -> None:
    global CASTER
    CASTER = room_table


def make_localizer(profile: str, seed: int = 0, **overrides) -> Localizer:
    """The profile on ROOM; the synthetic sonar is one exact ray per beam, so the filter models the same."""
    overrides = {
        "n_particles": 1000,
        "sonar_cone": False,
        "max_incidence_rad": None,
        "sonar_cycle_s": None,
        **overrides,
    }
    return Localizer(ROOM, ROBOT, profile_config(profile, **overrides), "r1", seed=seed, caster=CASTER)


def drive(loc: Localizer, bot: SyntheticRobot, steps: int, log: list | None = None):
    """Wander for `steps` SIPs; returns [(update, position error m, heading error rad, PoseEstimate)]."""
    out = []
    cmd = (0.3, 0.0)
    for _ in range(steps):
        odom, sonar = bot.step(*cmd)
        notices = loc.on_odometry(odom)
        est, more = loc.on_sonar(sonar)
        if log is not None:
            log.extend(notices + more)
        cmd = bot.wander_command(sonar)
        if est is not None:
            err = math.hypot(est.x_m - bot.true[0], est.y_m - bot.true[1])
            herr = abs(math.remainder(est.theta_rad - bot.true[2], 2 * math.pi))
            out.append((loc.stats.updates, err, herr, est))
    return out


def first_within(track, tol_m: float = 0.25, tol_rad: float = 0.25) -> int | None:
    for i, (n, _e, _h, _) in enumerate(track):
        if all(ee <= tol_m and hh <= tol_rad for _, ee, hh, _ in track[i : i + 5]) and len(track[i:]) >= 5:
            return n
    return None


@pytest.mark.parametrize(("profile", "within", "needed"), [("paper", 120, 1), ("default", 80, 3)])
def test_localizer_converges_from_a_uniform_belief_and_then_tracks(profile, within, needed):
    wins = 0
    # Start poses in free space (seed 1 used to start on the wall at x = 3).
    starts = [(1.5, 1.2, 0.0), (4.0, 3.0, 0.4), (4.5, 1.2, 0.8), (1.5, 2.0, 1.2)]
    for seed, start in enumerate(starts):
        loc = make_localizer(profile, seed)
        bot = SyntheticRobot(ROBOT, seed, start=start)
        track = drive(loc, bot, 150)
        at = first_within(track)
        if at is not None and at <= within:
            wins += 1
            tail = [e for n, e, _, _ in track if n >= at]
            assert np.median(tail) < 0.08
    assert wins >= needed  # the published filter (summed kernels, 1000 particles) is the slower one


def test_converged_flag_and_confidence_rise_with_a_good_fit_and_events_say_so():
    loc = make_localizer("default", seed=1)
    bot = SyntheticRobot(ROBOT, 1, start=(1.5, 1.2, 0.0))
    log: list = []
    track = drive(loc, bot, 150, log)
    assert track[-1][3].converged
    assert track[-1][3].confidence > 0.6
    assert track[0][3].confidence < 0.3  # a uniform belief is no confident estimate
    assert any(n.kind is EventKind.LOCALIZATION_OK for n in log)
    cov = np.array(track[-1][3].covariance).reshape(3, 3)
    assert np.allclose(cov, cov.T) and np.all(np.linalg.eigvalsh(cov) >= -1e-12)
    assert math.sqrt(cov[0, 0] + cov[1, 1]) < 0.25


def test_localizer_recovers_after_the_robot_is_carried_elsewhere():
    loc = make_localizer("default", seed=2)
    bot = SyntheticRobot(ROBOT, 2, start=(1.5, 1.2, 0.0))
    drive(loc, bot, 120)
    assert loc.converged
    bot.true[:] = (6.5, 3.0, 2.5)  # kidnap: odometry does not notice
    log: list = []
    track = drive(loc, bot, 250, log)
    assert any(n.kind is EventKind.LOCALIZATION_LOST for n in log)
    assert first_within(track) is not None
    assert track[-1][1] < 0.2


def test_flag_drops_when_the_estimate_jumps_to_another_mode():
    """A converged estimate that lands far from where odometry carried it is a new mode, not a track."""
    loc = make_localizer("default", seed=1)
    bot = SyntheticRobot(ROBOT, 1, start=(1.5, 1.2, 0.0))
    drive(loc, bot, 150)
    assert loc.converged
    pf = loc.filter
    pf.particles[:, 0] += 1.0  # the whole belief moves 1 m in one update
    log: list = []
    for _ in range(40):
        odom, sonar = bot.step(0.0, 0.0)
        log.extend(loc.on_odometry(odom))
        est, more = loc.on_sonar(sonar)
        log.extend(more)
        if est is not None:
            break
    assert any(n.kind is EventKind.LOCALIZATION_LOST and "jumped" in n.text for n in log)
    assert not loc.converged


def test_a_tracked_pose_gives_way_only_to_a_rival_that_leads_on_tests_in_a_row():
    """In a crowd an image of the right pose leads it now and then on one test: the flag and the belief stay;
    a rival that leads on consecutive tests (a wrong mode) clears the flag and takes half the belief."""
    loc = make_localizer("default", seed=6)
    bot = SyntheticRobot(ROBOT, 6, start=(1.5, 1.2, 0.0))
    drive(loc, bot, 150)
    assert loc.converged and loc.config.ambiguity_converged_checks == 2
    rival = (6.0, 3.0, 0.0)
    leads = iter([-0.2, 0.0, -0.2, -0.2])  # the rival's history fit minus the estimate's, test by test
    loc.ambiguity.verdict = lambda _pose, _odom: Verdict(0.5, 0.5 - next(leads), rival, 200)
    log: list = []
    tested = []
    while len(tested) < 4:
        before = loc.stats.rival_takeovers
        drive(loc, bot, 1, log)
        if loc.updates_since_check == 0:
            tested.append((loc.converged, loc.stats.rival_takeovers - before))
    assert tested[:3] == [(True, 0), (True, 0), (True, 0)], tested
    assert tested[3] == (False, 1), tested
    assert any("another pose" in n.text for n in log)


def _other_robot(stamp_ns: int, x: float, y: float, converged: bool = True) -> PoseEstimate:
    return PoseEstimate(
        stamp_ns=stamp_ns,
        robot_id="r2",
        map_id=ROOM.name,
        x_m=x,
        y_m=y,
        theta_rad=0.0,
        covariance=(0.0,) * 9,
        converged=converged,
        confidence=0.9,
        n_particles=1000,
    )


@pytest.mark.parametrize("known", [False, True])
def test_another_robots_echoes_count_for_the_pose_that_explains_them(known):
    """A converged robot turns on the spot beside a parked one. Told where it is (its published pose), the
    localizer expects its echoes: the readings keep fitting and they stay out of the ambiguity history."""
    loc = make_localizer("default", seed=3)
    bot = SyntheticRobot(ROBOT, 3, start=(1.5, 1.2, 0.0))
    drive(loc, bot, 150)
    assert loc.converged
    x, y, th = bot.true
    spots = [
        (x + math.cos(th + a), y + math.sin(th + a)) for a in np.linspace(0, 2 * math.pi, 16, endpoint=False)
    ]
    cx, cy = next(p for p in spots if distance_to_segments(np.array([p]), bot.segments)[0] > 0.4)
    bot.others = [(cx, cy, ROBOT.radius_m)]
    fits, errors = [], []
    for _ in range(80):
        odom, sonar = bot.step(0.0, 0.6)
        if known:
            loc.on_other_robot_pose(_other_robot(odom.stamp_ns, cx, cy))
        loc.on_odometry(odom)
        est, _ = loc.on_sonar(sonar)
        if est is not None:
            fits.append(loc.fit_ema)
            errors.append(math.hypot(est.x_m - bot.true[0], est.y_m - bot.true[1]))
    history_beams = sum(len(r) for _, r in loc.ambiguity.history)
    assert max(errors) < 0.1
    if known:
        assert min(fits) > 0.93 and history_beams < 8 * loc.config.ambiguity_history_updates
    else:
        assert min(fits) < 0.85 and history_beams == 8 * loc.config.ambiguity_history_updates


def test_only_fresh_converged_poses_of_other_robots_are_bodies():
    loc = make_localizer("default")
    loc.on_other_robot_pose(_other_robot(1_000_000_000, 2.0, 2.0))
    loc.on_other_robot_pose(_other_robot(1_000_000_000, 3.0, 3.0).model_copy(update={"robot_id": "r1"}))
    assert loc.other_robot_bodies(1_400_000_000).tolist() == [[2.0, 2.0, ROBOT.radius_m]]
    assert loc.other_robot_bodies(1_600_000_000) is None  # older than other_robot_max_age_s
    loc.on_other_robot_pose(_other_robot(1_500_000_000, 2.1, 2.0, converged=False))
    assert loc.other_robot_bodies(1_500_000_000) is None  # a lost robot does not know where it is
    off = make_localizer("default", other_robots=False)
    off.on_other_robot_pose(_other_robot(1_000_000_000, 2.0, 2.0))
    assert off.other_robot_bodies(1_000_000_000) is None


def _odom(stamp_ns: int, x: float, y: float, th: float) -> Odometry:
    return Odometry(stamp_ns=stamp_ns, robot_id="r1", x_m=x, y_m=y, theta_rad=th, v_mps=0.0, omega_radps=0.0)


def test_link_loss_widens_the_belief_and_clears_the_converged_flag():
    loc = make_localizer("default", seed=3)
    bot = SyntheticRobot(ROBOT, 3, start=(1.5, 1.2, 0.0))
    drive(loc, bot, 120)
    assert loc.converged
    spread_before = np.std(loc.filter.particles[:, 0])
    bot.stamp_ns += 5_000_000_000  # 5 s of silence, then the robot re-appears
    odom, _ = bot.step(0.0, 0.0)
    notices = loc.on_odometry(odom)
    assert [n.kind for n in notices] == [EventKind.LOCALIZATION_LOST]
    assert "link loss" in notices[0].text
    assert not loc.converged
    assert np.std(loc.filter.particles[:, 0]) > 3 * spread_before
    assert loc.stats.link_losses == 1
    track = drive(loc, bot, 150)
    assert loc.converged and track[-1][1] < 0.2


def test_odometry_reset_is_not_taken_for_motion():
    loc = make_localizer("default", seed=4)
    bot = SyntheticRobot(ROBOT, 4, start=(1.5, 1.2, 0.0))
    drive(loc, bot, 120)
    assert loc.converged
    bot.odom[:] = 0.0  # the bridge reconnected and the firmware restarted odometry at (0, 0, 0)
    track = drive(loc, bot, 60)
    assert loc.stats.odometry_jumps == 1
    assert track[-1][1] < 0.2


def test_sonar_before_any_odometry_is_dropped_with_a_reason():
    loc = make_localizer("paper")
    sonar = Sonar(stamp_ns=1, robot_id="r1", ranges_m={i: 1.0 for i in range(8)}, max_range_m=4.335)
    est, notices = loc.on_sonar(sonar)
    assert est is None
    assert notices[0].drop_reason == "sonar before any odometry"


def test_stale_or_repeated_odometry_is_dropped():
    loc = make_localizer("paper")
    assert loc.on_odometry(_odom(2_000, 0, 0, 0)) == []
    notices = loc.on_odometry(_odom(1_000, 0, 0, 0))
    assert notices[0].drop_reason == "odometry stamp not newer than the last"


def test_an_update_waits_for_all_eight_front_beams_and_ignores_rear_and_invalid_ones():
    loc = make_localizer("paper")
    loc.on_odometry(_odom(1_000, 0, 0, 0))
    part = Sonar(
        stamp_ns=2_000, robot_id="r1", ranges_m={0: 1.0, 1: 1.2, 9: 0.5, 10: 0.7, 2: 0.0}, max_range_m=4.335
    )
    est, _ = loc.on_sonar(part)
    assert est is None and sorted(loc.pending) == [0, 1]
    rest = Sonar(stamp_ns=3_000, robot_id="r1", ranges_m={i: 2.0 for i in range(2, 8)}, max_range_m=4.335)
    est, _ = loc.on_sonar(rest)
    assert est is not None and est.n_particles == 1000 and loc.pending == {}


def test_particle_cloud_is_downsampled_and_weights_sum_to_one():
    loc = make_localizer("paper")
    cloud = loc.particle_cloud(123, max_points=100)
    assert len(cloud.particles) == 100 and cloud.stamp_ns == 123
    assert abs(sum(cloud.weights) - 1.0) < 1e-6


def test_gating_skips_updates_until_the_robot_has_moved_far_enough():
    loc = make_localizer("paper", gate_distance_m=0.2, gate_angle_rad=0.5)
    bot = SyntheticRobot(ROBOT, 5, start=(1.5, 1.2, 0.0))
    track = drive(loc, bot, 60)  # ~1.8 m at 0.3 m/s
    assert 3 <= len(track) <= 12
    assert loc.stats.gated > 30


def test_all_sonar_set_waits_for_every_ring_heard_from_and_copes_without_a_rear_ring():
    loc = make_localizer("paper", sonar_set="all")
    loc.on_odometry(_odom(1_000, 0, 0, 0))
    front = Sonar(stamp_ns=2_000, robot_id="r1", ranges_m={i: 2.0 for i in range(8)}, max_range_m=4.335)
    est, _ = loc.on_sonar(front)
    assert est is not None  # no rear ring heard: 8 front beams make an update
    both = Sonar(stamp_ns=3_000, robot_id="r1", ranges_m={i: 2.0 for i in range(16)}, max_range_m=4.335)
    assert loc.on_sonar(both)[0] is not None
    rear_only = Sonar(
        stamp_ns=4_000, robot_id="r1", ranges_m={i: 2.0 for i in range(8, 16)}, max_range_m=4.335
    )
    assert loc.on_sonar(rear_only)[0] is None  # the front ring is still heard from: wait for it
    front_again = Sonar(stamp_ns=5_000, robot_id="r1", ranges_m={i: 2.0 for i in range(8)}, max_range_m=4.335)
    est, _ = loc.on_sonar(front_again)
    assert est is not None and loc.stats.updates == 3
