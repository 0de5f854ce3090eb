"""Planning on synthetic maps: paths exist, keep the inflation distance, and fail cleanly when blocked."""

from __future__ import annotations

import numpy as np
import pytest

from schemas.prior_map import PriorMap
from schemas.robot_model import robot_model
from services.navigator.grid import rasterize
from services.navigator.planner import CostField, astar, path_length_m, plan
from tests.navigator.kinematic import ROOMS, clearance

ROBOT = robot_model("p3dx")
INFLATION = ROBOT.radius_m + 0.1


def _sampled(path: list[tuple[float, float]], step_m: float = 0.02) -> np.ndarray:
    pts = []
    for a, b in zip(path, path[1:], strict=False):
        n = max(2, int(np.hypot(b[0] - a[0], b[1] - a[1]) / step_m) + 1)
        t = np.linspace(0, 1, n)[:, None]
        pts.append(np.asarray(a) + t * (np.asarray(b) - np.asarray(a)))
    return np.concatenate(pts)


def test_rasterized_grid_marks_walls_obstacles_and_outside_as_occupied() -> None:
    grid = rasterize(ROOMS, 0.1, INFLATION)
    occupied_at = lambda x, y: bool(grid.occupied[tuple(grid.to_cell(np.array([x, y]))[0])])  # noqa: E731
    assert occupied_at(2.0, 2.5)  # inside the box
    assert occupied_at(4.0, 1.0)  # on the interior wall
    assert occupied_at(-0.1, 2.0)  # outside the outline
    assert not occupied_at(4.0, 2.5)  # the doorway
    assert not occupied_at(6.0, 2.5)


def test_path_leads_through_the_door_between_rooms() -> None:
    grid = rasterize(ROOMS, 0.1, INFLATION)
    path = plan(grid, (1.0, 1.0), (7.0, 4.0))
    assert path is not None
    assert np.allclose(path[-1], (7.0, 4.0), atol=0.1)
    pts = _sampled(path)
    crossing = pts[np.argmin(np.abs(pts[:, 0] - 4.0))]
    assert 2.0 < crossing[1] < 3.0, "the path crosses the wall line only in the doorway"
    straight = np.hypot(6.0, 3.0)
    assert straight <= path_length_m(path) < 1.25 * straight


def test_path_keeps_the_inflation_distance_from_every_wall_and_obstacle() -> None:
    grid = rasterize(ROOMS, 0.1, INFLATION)
    segments = ROOMS.segments()
    for start, goal in [((1.0, 1.0), (1.0, 4.0)), ((0.8, 2.5), (3.2, 2.5)), ((1.0, 4.2), (7.0, 0.8))]:
        path = plan(grid, start, goal)
        assert path is not None
        worst = min(clearance(tuple(p), segments) for p in _sampled(path[1:-1] if len(path) > 3 else path))
        # Allow for rasterization: a cell's clearance is measured to the nearest occupied cell's edge.
        assert worst >= INFLATION - grid.resolution_m, f"{start}->{goal} comes {worst:.3f} m from a wall"


def test_no_path_when_the_door_is_closed() -> None:
    closed = PriorMap(
        name="closed", outline=ROOMS.outline, walls=(((4.0, 0.0), (4.0, 5.0)),), obstacles=ROOMS.obstacles
    )
    grid = rasterize(closed, 0.1, INFLATION)
    assert plan(grid, (1.0, 1.0), (7.0, 4.0)) is None
    assert astar(grid, (1.0, 1.0), (3.5, 4.5)) is not None


def test_no_path_through_a_door_narrower_than_the_inflated_robot() -> None:
    narrow = PriorMap(
        name="narrow", outline=ROOMS.outline, walls=(((4.0, 0.0), (4.0, 2.2)), ((4.0, 2.8), (4.0, 5.0)))
    )
    grid = rasterize(narrow, 0.05, INFLATION)
    assert plan(grid, (1.0, 1.0), (7.0, 4.0)) is None
    assert plan(rasterize(narrow, 0.05, 0.2), (1.0, 1.0), (7.0, 4.0)) is not None


def test_goal_inside_an_obstacle_is_snapped_only_when_close() -> None:
    grid = rasterize(ROOMS, 0.1, INFLATION)
    near_edge = plan(grid, (1.0, 1.0), (1.6, 2.5))  # 0.1 m inside the box
    assert near_edge is not None and clearance(near_edge[-1], ROOMS.segments()) >= INFLATION - 0.1
    assert plan(grid, (1.0, 1.0), (2.0, 2.5)) is None  # the box's middle is 0.5 m from free space + inflation


@pytest.mark.parametrize("goal", [(7.0, 4.0), (0.6, 4.4)])
def test_dijkstra_cost_field_agrees_with_astar(goal: tuple[float, float]) -> None:
    grid = rasterize(ROOMS, 0.1, INFLATION)
    field = CostField(grid)
    assert field.solve((1.0, 1.0))
    cell = tuple(grid.to_cell(np.asarray(grid.nearest_traversable(goal, 0.5)))[0])
    via_field = field.path_to(cell)
    via_astar = plan(grid, (1.0, 1.0), goal)
    assert via_field is not None and via_astar is not None
    assert path_length_m(via_field) == pytest.approx(path_length_m(via_astar), rel=0.1)


def test_remaining_distance_is_measured_along_the_path_past_waypoints() -> None:
    from services.navigator.planner import remaining_m

    path = [(0.0, 0.0), (2.0, 0.0), (2.0, 2.0)]
    assert remaining_m(path, (0.0, 0.0)) == pytest.approx(4.0)
    assert remaining_m(path, (2.1, 0.5)) == pytest.approx(1.5 + 0.1)
    assert remaining_m(path, (1.0, 0.0)) > remaining_m(path, (2.0, 1.0))
