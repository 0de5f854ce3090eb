"""Wander: the utility target chooser prefers unvisited floor the cameras' tables lack, and explores faster
than a random walk on the kinematic robot."""

from __future__ import annotations

import math

import numpy as np

from schemas.prior_map import PriorMap
from schemas.robot_model import robot_model
from services.navigator.core import NavigatorConfig, NavigatorCore
from services.navigator.grid import rasterize
from services.navigator.wander import ExplorationMemory, FrontierExplorer, WanderConfig
from tests.navigator.kinematic import ROOMS, KinematicRobot, run

ROBOT = robot_model("p3dx")


def _explorer() -> tuple[ExplorationMemory, FrontierExplorer]:
    grid = rasterize(ROOMS, 0.1, ROBOT.radius_m + 0.1)
    memory = ExplorationMemory(grid, WanderConfig())
    return memory, FrontierExplorer(grid, memory, WanderConfig())


def test_explorer_heads_for_the_unvisited_room() -> None:
    memory, explorer = _explorer()
    centres = memory.centres()
    memory.visits[centres[..., 0] < 4.0] = 1  # the left room is done
    choice = explorer.choose((1.0, 1.0, 0.0), 0)
    assert choice is not None
    cell, path = choice
    assert centres[cell][0] > 4.0
    assert path[0] == (1.0, 1.0) and path[-1][0] > 4.0


def test_explorer_skips_floor_the_tables_already_answer() -> None:
    memory, explorer = _explorer()
    centres = memory.centres()
    memory.visits[centres[..., 0] < 4.0] = 1
    for xy in centres[centres[..., 0] > 4.0]:
        if xy[1] < 3.5:
            memory.record_table((float(xy[0]), float(xy[1])), answered=True)
    cell, _ = explorer.choose((1.0, 1.0, 0.0), 0)
    assert centres[cell][0] > 4.0 and centres[cell][1] > 3.5


def test_visited_floor_the_tables_lack_keeps_a_small_need() -> None:
    memory, _ = _explorer()
    xy = (6.0, 1.0)
    memory.mark_visited(xy)
    memory.record_table(xy, answered=False)
    need = memory.need()[memory.cell_of(xy)]
    assert 0.0 < need < 1.0
    memory.record_table(xy, answered=True)
    assert memory.need()[memory.cell_of(xy)] == 0.0


def test_explorer_reports_nothing_left_when_all_is_visited() -> None:
    memory, explorer = _explorer()
    memory.visits[:] = 1
    assert explorer.choose((1.0, 1.0, 0.0), 0) is None


def test_blacklisted_cell_is_skipped_until_it_expires() -> None:
    memory, explorer = _explorer()
    first, _ = explorer.choose((1.0, 1.0, 0.0), 0)
    explorer.blacklist(first, 0)
    second, _ = explorer.choose((1.0, 1.0, 0.0), 1)
    assert second != first
    later, _ = explorer.choose((1.0, 1.0, 0.0), int(explorer.config.blacklist_s * 1e9) + 1)
    assert later == first


def _explored(wander: str, seconds: float) -> tuple[float, int]:
    core = NavigatorCore(ROOMS, ROBOT, NavigatorConfig(wander=wander, seed=3))
    body = KinematicRobot(ROBOT, ROOMS, (1.0, 1.0, 0.0))
    run(core, body, seconds)
    return core.explored_frac(), body.stalls


def test_exploration_beats_random_walk_on_explored_fraction() -> None:
    explore, explore_stalls = _explored("explore", 120.0)
    random, random_stalls = _explored("random", 120.0)
    assert explore > random + 0.05, (explore, random)
    assert explore > 0.3  # the lane sweep finishes a room before the next: fewer cells touched early
    assert explore_stalls == 0 and random_stalls == 0


def test_unlocalized_wander_is_reactive_and_still_moves() -> None:
    core = NavigatorCore(ROOMS, ROBOT, NavigatorConfig(wander="explore"))
    body = KinematicRobot(ROBOT, ROOMS, (6.0, 2.5, 0.0))
    results = run(core, body, 30.0, converged=False)
    assert body.distance_m > 3.0 and body.stalls == 0
    assert all(not r.state.path for r in results)
    assert float(np.sum(core.memory.visits)) == 0.0, "an unconverged pose does not count as a visit"


def test_visited_floor_is_asked_about_only_after_the_tables_had_time_to_learn_it() -> None:
    grid = rasterize(ROOMS, 0.1, ROBOT.radius_m + 0.1)
    memory = ExplorationMemory(grid, WanderConfig(probe_delay_s=5.0))
    xy = (6.0, 1.0)
    memory.mark_visited(xy)
    t0 = 10_000_000_000
    assert memory.probe_points(10, t0) == []
    assert memory.probe_points(10, t0 + int(0.5 * memory.config.probe_delay_s * 1e9)) == []
    later = memory.probe_points(10, t0 + int(memory.config.probe_delay_s * 1e9))
    assert memory.cell_of(xy) in [memory.cell_of(p) for p in later]


def test_floor_the_tables_lacked_is_asked_again_until_they_answer() -> None:
    grid = rasterize(ROOMS, 0.1, ROBOT.radius_m + 0.1)
    memory = ExplorationMemory(grid, WanderConfig(probe_delay_s=5.0))
    xy = (6.0, 1.0)
    memory.mark_visited(xy)
    assert memory.probe_points(10, 0) == []  # visited just now
    t0 = int(memory.config.probe_delay_s * 1e9)
    cell = memory.cell_of(xy)
    assert cell in [memory.cell_of(p) for p in memory.probe_points(10, t0)]
    memory.record_table(xy, answered=False)  # the table had not learned it yet
    assert cell not in [memory.cell_of(p) for p in memory.probe_points(10, t0 + 1_000_000_000)]
    again = t0 + int(memory.config.reprobe_s * 1e9)
    assert cell in [memory.cell_of(p) for p in memory.probe_points(10, again)]
    memory.record_table(xy, answered=True)
    assert memory.need()[cell] == 0.0
    assert cell not in [memory.cell_of(p) for p in memory.probe_points(10, again * 3)]


def test_no_floor_counts_as_hidden_while_no_table_has_answered_anything() -> None:
    memory, _ = _explorer()
    centres = memory.centres()
    for xy in centres[centres[..., 0] < 3.0]:
        memory.record_table((float(xy[0]), float(xy[1])), answered=False)
    assert not memory.hidden_share().any()
    memory.record_table((1.0, 4.5), answered=True)
    assert memory.hidden_share().max() > 0.5


CORRIDOR = PriorMap(name="corridor", outline=((0.0, 0.0), (14.0, 0.0), (14.0, 2.0), (0.0, 2.0)))


def _corridor_span_m(open_turns: bool, seed: int) -> float:
    """How much of a 14 x 2 m corridor an unlocalized robot's walk spans in 90 s."""
    core = NavigatorCore(CORRIDOR, ROBOT, NavigatorConfig(wander="explore", seed=seed))
    if not open_turns:
        core.sonar.open_headings = lambda _now: []  # the random-angle turn of the plain walk
    body = KinematicRobot(ROBOT, CORRIDOR, (7.0, 1.0, math.pi / 2))
    xs: list[float] = []
    run(core, body, 90.0, converged=False, until=lambda _res: xs.append(body.x))
    assert body.stalls == 0
    return max(xs) - min(xs)


def test_an_unlocalized_robot_turns_along_a_corridor_towards_its_ends() -> None:
    seeds = range(4)
    along = [_corridor_span_m(True, s) for s in seeds]
    plain = [_corridor_span_m(False, s) for s in seeds]
    assert min(along) > 8.0, along  # reaches both ends' features, or nearly
    assert np.median(along) > np.median(plain) + 3.0, (along, plain)
