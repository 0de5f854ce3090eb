"""The localizer as a real service process on a real router: odometry and sonar in, poses and clouds out."""

from __future__ import annotations

import time

from schemas.messages import Event, EventKind, ParticleCloud, PoseEstimate
from schemas.prior_map import save_prior_map
from schemas.robot_model import robot_model
from tests.localizer.synthetic import ROOM, SyntheticRobot
from tests.support import Inbox, wait_for


def test_localizer_service_publishes_poses_clouds_and_a_localization_event(bus, start_service, tmp_path):
    map_file = tmp_path / "room.map.yaml"
    save_prior_map(ROOM, map_file)
    config = {
        "map_file": str(map_file),
        "model": "p3dx",
        "table_cache_dir": str(tmp_path / "cache"),
        "profile": "default",
        "particles_period_s": 0.2,
        # The synthetic sonar is one exact ray per beam, all 8 in every message.
        "overrides": {
            "n_particles": 1000,
            "sonar_cone": False,
            "max_incidence_rad": None,
            "sonar_cycle_s": None,
        },
    }
    poses, clouds, events = Inbox(), Inbox(), Inbox()
    bus.subscribe(bus.keys.pose("r1"), PoseEstimate, poses)
    bus.subscribe(bus.keys.particles("r1"), ParticleCloud, clouds)
    bus.subscribe(bus.keys.event(EventKind.LOCALIZATION_OK.value), Event, events)
    start_service("localizer", "r1", config=config)
    bot = SyntheticRobot(robot_model("p3dx"), seed=1, start=(1.5, 1.2, 0.0))
    cmd = (0.3, 0.0)
    deadline = time.monotonic() + 40
    sent = 0
    truth: dict[int, tuple[float, float]] = {}  # stamp -> true position (the service may lag behind)

    def near_truth(p: PoseEstimate) -> bool:
        tx, ty = truth[p.stamp_ns]
        return p.converged and abs(p.x_m - tx) < 0.3 and abs(p.y_m - ty) < 0.3

    while time.monotonic() < deadline and sent < 800:
        odom, sonar = bot.step(*cmd)
        truth[odom.stamp_ns] = (float(bot.true[0]), float(bot.true[1]))
        bus.put(bus.keys.odom("r1"), odom)
        bus.put(bus.keys.sonar("r1"), sonar)
        cmd = bot.wander_command(sonar)
        sent += 1
        time.sleep(0.02)
        got = poses.all()
        if len(got) > 60 and near_truth(got[-1]):
            break
    wait_for(lambda: poses.all(), 10, "pose estimates")
    last = poses.all()[-1]
    assert last.robot_id == "r1" and last.map_id == "room" and last.n_particles > 0
    assert all(p.stamp_ns in truth for p in poses.all())  # stamped with sensor time, never the wall clock
    assert near_truth(last), f"no converged pose near the truth after {sent} SIPs: {last}"
    wait_for(lambda: clouds.all(), 5, "a particle cloud")
    assert 0 < len(clouds.all()[-1].particles) <= 300
    wait_for(lambda: events.all(), 5, "a LOCALIZATION_OK event")
    assert events.all()[0].robot_id == "r1"
