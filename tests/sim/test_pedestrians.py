"""Simulated people behave as pedestrians: they wait for a robot in their way, step round one that stays,
and otherwise walk exactly their schedule; the same robot motion gives the same people."""

from __future__ import annotations

import math

import pytest

from sim.people import person_position
from sim.simulation import Simulation
from sim.world import Person, World

PATH = ((1.0, 5.0), (9.0, 5.0))  # 8 m east along y = 5, in the middle of a 10 × 10 m room


def _world(robot_start: tuple[float, float, float], person: Person) -> World:
    return World(
        name="pedestrians",
        prior_map="unused.map.yaml",
        outline=((0, 0), (10, 0), (10, 10), (0, 10)),
        robots=({"id": "r1", "start": robot_start, "watchdog_ms": 0},),
        people=(person,),
    )


def _gap_m(sim: Simulation, name: str) -> float:
    """Edge-to-edge distance between the person and the robot."""
    (px, py), r = sim.people()[name], sim.robot("r1")
    radius = next(p.radius_m for p in sim.world.people if p.name == name)
    return math.hypot(px - r.x_m, py - r.y_m) - radius - r.model.radius_m


def test_person_waits_for_a_robot_standing_on_its_path_and_walks_on_when_it_leaves() -> None:
    person = Person(name="p", path=PATH, speed_mps=1.0, start_s=0.0, pause_s=5.0)
    sim = Simulation(_world((4.0, 5.0, math.pi / 2), person), seed=0)
    sim.step(3.0)  # unhindered it would be at x = 4, inside the robot
    x_waiting = sim.people()["p"][0]
    assert 0.05 <= _gap_m(sim, "p") <= 0.62
    sim.step(0.5)
    assert sim.people()["p"] == (x_waiting, 5.0), "waits in place, on its path"
    sim.set_command("r1", 0.3, 0.0)  # the robot drives north, off the path, and stops there
    sim.step(3.0)
    sim.set_command("r1", 0.0, 0.0)
    sim.step(2.0)
    assert sim.robot("r1").y_m > 5.6
    x, y = sim.people()["p"]
    assert x > x_waiting + 0.5 and y == 5.0, "walks on along its path"
    last = sim.people()["p"]
    while "p" in sim.people() and sim.t_s < 20.0:
        last = sim.people()["p"]
        sim.step(0.1)
    assert last[0] == pytest.approx(9.0, abs=0.11), "walks to the end of its path"
    assert sim.t_s > 8.0 + 2.0, "later than its schedule, by the time it waited"


def test_person_steps_round_a_robot_that_stays_in_its_way_and_rejoins_its_path() -> None:
    person = Person(name="p", path=PATH, speed_mps=1.0, start_s=0.0, pause_s=5.0)
    sim = Simulation(_world((4.0, 5.1, 0.0), person), seed=0)  # a little north of the path
    gaps, offsets = [], []
    for _ in range(150):  # 15 s
        sim.step(0.1)
        gaps.append(_gap_m(sim, "p"))
        offsets.append(sim.people()["p"][1] - 5.0)
    assert min(gaps) >= 0.04, "never walks into the robot"
    assert min(offsets) < -0.4 and max(offsets) <= 1e-9, "stepped south, away from the robot"
    assert min(offsets) >= -0.6 - 1e-9
    x, y = sim.people()["p"]
    assert x > 6.0 and y == 5.0, "passed the robot and rejoined its path"
    assert not sim.robot("r1").stalled


def test_sidestep_goes_the_other_way_when_a_wall_is_on_the_robots_far_side() -> None:
    person = Person(name="p", path=((1.0, 0.4), (9.0, 0.4)), speed_mps=1.0, pause_s=5.0)
    sim = Simulation(_world((4.0, 0.3, 0.0), person), seed=0)  # south of the path, wall at y = 0
    ys = []
    for _ in range(150):
        sim.step(0.1)
        ys.append(sim.people()["p"][1])
    assert min(ys) >= 0.4 - 1e-9 and max(ys) > 0.8, "stepped north, away from the wall"
    assert sim.people()["p"][0] > 6.0


def test_person_with_no_robot_near_walks_exactly_its_schedule() -> None:
    sim = Simulation("paper", seed=0)  # the robot stands at its start, > 1 m from the visitor's path
    (person,) = sim.world.people
    on_stage = 0
    for _ in range(1200):  # 120 s: two passes and the pause between them
        sim.step(0.1)
        expected = person_position(person, sim.t_s)
        assert sim.people().get(person.name) == expected
        on_stage += expected is not None
    assert 0 < on_stage < 1200


def test_same_seed_and_commands_give_identical_people() -> None:
    person = Person(name="p", path=PATH, speed_mps=1.1, start_s=0.5, pause_s=2.0)

    def run() -> list[tuple[float, float] | None]:
        sim = Simulation(_world((5.0, 3.5, math.pi / 2), person), seed=3)
        out = []
        for k in range(200):  # the robot crosses the path, stops on it, leaves
            sim.set_command("r1", 0.3 if k < 50 or k > 130 else 0.0, 0.0)
            sim.step(0.1)
            out.append(sim.people().get("p"))
        return out

    a, b = run(), run()
    assert a == b
    assert a != [person_position(person, 0.1 * (k + 1)) for k in range(200)], "the robot did interfere"


def test_person_with_no_room_to_step_round_goes_another_way_then_walks_its_next_pass() -> None:
    corridor = ((1.0, 0.3), (9.0, 0.3))  # along the south wall: no room beside the robot
    person = Person(name="p", path=corridor, speed_mps=1.0, start_s=0.0, pause_s=3.0)
    world = _world((4.0, 0.3, 0.0), person).model_copy(
        update={"outline": ((0, 0), (10, 0), (10, 0.75), (0, 0.75))}
    )
    sim = Simulation(world, seed=0)
    sim.step(10.0)
    assert "p" in sim.people() and _gap_m(sim, "p") >= 0.04, "waits in front of the robot"
    sim.step(6.0)  # 12 s of waiting
    assert "p" not in sim.people(), "gave up this pass"
    sim.step(4.0)
    x, y = sim.people()["p"]
    assert x > 4.5 and y == 0.3, "the next pass walks back from the far end"
