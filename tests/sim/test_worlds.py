"""The shipped worlds: valid, prior maps beside them, robots in free space, cameras placed as described."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
import yaml

from schemas.prior_map import load_prior_map, points_in_polygon
from services.runtime.errors import UserError
from sim.simulation import Simulation
from sim.world import WORLDS_DIR, CameraSpec, World, load_world
from sim.world_check import world_problems

SHIPPED = ("paper", "office", "hall")


def floor_grid(world: World, step_m: float = 0.2) -> np.ndarray:
    """Free floor points of a world's prior map on a grid."""
    pm = world.make_prior_map()
    x0, y0, x1, y1 = pm.bounds()
    gx, gy = np.meshgrid(np.arange(x0 + step_m / 2, x1, step_m), np.arange(y0 + step_m / 2, y1, step_m))
    pts = np.column_stack([gx.ravel(), gy.ravel()])
    return pts[pm.is_free(pts)]


def faces_with_heights(world: World) -> list[tuple[np.ndarray, np.ndarray, float]]:
    """Every vertical face as (a, b, height_m): outline, walls (centre lines), solids."""
    faces = []

    def closed(poly, h):
        p = np.asarray(poly, dtype=float)
        for a, b in zip(p, np.roll(p, -1, axis=0), strict=True):
            faces.append((a, b, h))

    closed(world.outline, world.outline_height_m)
    for w in world.walls:
        p = np.asarray(w.points, dtype=float)
        for a, b in zip(p[:-1], p[1:], strict=True):
            faces.append((a, b, w.height_m))
    for s in world.solids:
        closed(s.polygon, s.height_m)
    return faces


def seen_by(world: World, cam: CameraSpec, pts: np.ndarray) -> np.ndarray:
    """Floor points inside the image (pinhole + distortion via OpenCV) and not hidden by any face."""
    rot, t = cam.world_to_camera()
    p3 = np.column_stack([pts, np.zeros(len(pts))])
    in_front = (p3 @ rot.T + t)[:, 2] > 0.1
    uv = cv2.projectPoints(p3, cv2.Rodrigues(rot)[0], t, cam.camera_matrix(), np.asarray(cam.distortion))[0]
    uv = uv.reshape(-1, 2)
    inside = in_front & (uv[:, 0] >= 0) & (uv[:, 0] < cam.width) & (uv[:, 1] >= 0) & (uv[:, 1] < cam.height)
    eye = np.asarray(cam.position_m)
    hidden = np.zeros(len(pts), dtype=bool)
    d = pts - eye[:2]
    for a, b, h in faces_with_heights(world):
        e = b - a
        denom = d[:, 0] * e[1] - d[:, 1] * e[0]
        w = a - eye[:2]
        with np.errstate(divide="ignore", invalid="ignore"):
            s = (w[0] * e[1] - w[1] * e[0]) / denom  # along the sight line, 0 = camera, 1 = floor point
            u = (w[0] * d[:, 1] - w[1] * d[:, 0]) / denom
        crosses = (s > 1e-6) & (s < 1 - 1e-3) & (u >= 0) & (u <= 1)
        hidden |= crosses & (eye[2] * (1 - s) < h)
    return inside & ~hidden


@pytest.mark.parametrize("name", SHIPPED)
def test_shipped_world_has_its_prior_map_beside_it(name):
    world = load_world(name)
    assert world.load_prior_map() == world.make_prior_map()
    assert (WORLDS_DIR / world.prior_map).exists()
    assert load_prior_map(WORLDS_DIR / f"{name}.map.yaml").name == name


@pytest.mark.parametrize("name", SHIPPED)
def test_prior_map_leaves_out_the_small_clutter(name):
    world = load_world(name)
    clutter = [s for s in world.solids if not s.in_prior_map]
    assert clutter, "each world has something the map does not show"
    obstacles = world.load_prior_map().obstacles
    assert all(s.polygon not in obstacles for s in clutter)
    assert len(obstacles) == len(world.solids) - len(clutter)


@pytest.mark.parametrize("name", SHIPPED)
def test_robots_start_in_free_space_on_distinct_ports(name):
    world = load_world(name)
    sim = Simulation(world)
    for spec in world.robots:
        assert sim.is_free(spec.start[0], spec.start[1], spec.id), spec.id
    assert len({r.port for r in world.robots}) == len(world.robots)
    assert [r.port for r in world.robots] == list(range(8101, 8101 + len(world.robots)))


@pytest.mark.parametrize("name", SHIPPED)
def test_cameras_are_realistic_fixed_cameras(name):
    world = load_world(name)
    assert world.cameras
    for cam in world.cameras:
        assert (cam.width, cam.height) == (640, 480)
        assert 450 <= cam.fx <= 550 and abs(cam.fy / cam.fx - 1) < 0.02
        assert 2.5 <= cam.position_m[2] <= 3.5
        assert -0.15 <= cam.distortion[0] <= -0.05
        rot, _ = cam.world_to_camera()
        tilt_deg = np.degrees(np.arcsin(-rot[2, 2]))  # optical axis below the horizon
        assert 20 < tilt_deg < 70, "looking down obliquely"


def test_paper_is_a_6_by_5_m_arena_with_one_camera_seeing_most_but_not_one_corner():
    world = load_world("paper")
    x0, y0, x1, y1 = world.make_prior_map().bounds()
    assert (x1 - x0, y1 - y0) == (6.0, 5.0)
    assert len(world.cameras) == 1 and len(world.people) == 1
    pts = floor_grid(world)
    seen = seen_by(world, world.cameras[0], pts)
    assert seen.mean() > 0.6, f"camera sees {seen.mean():.0%} of the floor"
    corner = points_in_polygon(pts, np.array([(5.0, 4.0), (6, 4.0), (6, 5), (5.0, 5)]))
    assert corner.sum() > 10 and not seen[corner].any(), "the north-east corner is hidden"


def test_office_has_two_robots_and_two_cameras_whose_views_partly_overlap():
    world = load_world("office")
    assert [r.port for r in world.robots] == [8101, 8102]
    pts = floor_grid(world)
    a, b = (seen_by(world, cam, pts) for cam in world.cameras)
    both, either = (a & b).sum(), (a | b).sum()
    assert both > 20, "the views overlap"
    assert both < 0.5 * either, "...only partly"


def test_hall_is_nearly_symmetric():
    world = load_world("hall")
    pm = world.make_prior_map()
    cx, cy = 6.0, 4.0
    centres = [np.asarray(p).mean(axis=0) for p in pm.obstacles]
    mirrored = [np.array([2 * cx - c[0], 2 * cy - c[1]]) for c in centres]
    matched = sum(any(np.allclose(m, c, atol=0.05) for c in centres) for m in mirrored)
    assert matched >= len(centres) - 1, "all but a few features have a point-symmetric twin"
    assert matched < len(centres), "...but not all: the hall is only nearly symmetric"


@pytest.mark.parametrize("name", SHIPPED)
def test_people_walk_in_free_space(name):
    world = load_world(name)
    sim = Simulation(world)
    for person in world.people:
        path = np.asarray(person.path + ((person.path[0],) if person.loop else ()))
        for a, b in zip(path[:-1], path[1:], strict=True):
            for f in np.linspace(0, 1, 25):
                x, y = a + f * (b - a)
                assert sim.scene.clearance_m(x, y) > person.radius_m, (person.name, x, y)
                assert sim.is_free(x, y), (person.name, x, y)


def _broken_world(tmp_path, change) -> str:  # noqa: ANN001 - a function editing the paper world's data
    """The paper world with `change` applied, as a file; returns its path."""
    data = yaml.safe_load((WORLDS_DIR / "paper.yaml").read_text(encoding="utf-8"))
    data["prior_map"] = str(WORLDS_DIR / "paper.map.yaml")
    change(data)
    path = tmp_path / "broken.yaml"
    path.write_text(yaml.safe_dump(data), encoding="utf-8")
    return str(path)


def _problems(path: str) -> list[str]:
    with pytest.raises(UserError) as refused:
        load_world(path)
    assert all(line.startswith(f"{path}: ") for line in refused.value.lines), refused.value.lines
    return [line.removeprefix(f"{path}: ") for line in refused.value.lines]


def _second_robot(data: dict, **fields) -> None:
    data["robots"].append({**data["robots"][0], "id": "r2", "port": 8102, "start": [4.0, 1.0, 0.0], **fields})


@pytest.mark.parametrize(
    ("change", "expected"),
    [
        (
            lambda d: d["robots"][0].update(start=[2.5, 3.6, 0.0]),
            "robot r1: start (2.5, 3.6) is inside solid 0 (the one at (2, 3.3)): move it to free floor, at least "
            "0.25 m from every wall and solid",
        ),
        (
            lambda d: d["robots"][0].update(start=[7.0, 1.0, 0.0]),
            "robot r1: start (7, 1) is outside the outline",
        ),
        (
            lambda d: d["robots"][0].update(start=[4.2, 2.05, 0.0]),
            "robot r1: start (4.2, 2.05) is 0.15 m from a wall or solid; the body needs 0.25 m: move it",
        ),
        (
            lambda d: d["robots"][0].update(start=[4.85, 4.0, 0.0]),  # against the partition
            "robot r1: start (4.85, 4) is 0.21 m from a wall or solid",
        ),
        (
            lambda d: _second_robot(d, start=[1.6, 1.3, 0.0]),
            "robots r1 and r2: starts 0.20 m apart; their bodies need 0.50 m: move one",
        ),
        (
            lambda d: _second_robot(d, port=8101),
            "port 8101 is taken by robot r1 and robot r2: give each its own port",
        ),
        (
            lambda d: d["robots"][0].update(port=8180),
            "port 8180 is taken by robot r1 and the cameras' http_port",
        ),
        (lambda d: _second_robot(d, id="r1"), "robot id 'r1' is used 2 times: give each robot its own id"),
        (
            lambda d: d["cameras"].append({**d["cameras"][0]}),
            "camera id 'cam0' is used 2 times: give each camera its own id",
        ),
        (
            lambda d: _second_robot(d, model="p9dx"),
            "robot r2: model: no robot parameter file for model 'p9dx'",
        ),
        (
            lambda d: d["people"][0].update(path=[[3.0, 1.7], [5.0, 1.7]]),  # through the pillar
            "person visitor: path segment 0 (3, 1.7) -> (5, 1.7) crosses a wall or solid: move the path at least "
            "0.22 m (the person's radius) away from walls and solids",
        ),
        (
            lambda d: d["people"][0].update(path=[[3.0, 2.05], [5.0, 2.05]]),  # brushing past it
            "person visitor: path segment 0 (3, 2.05) -> (5, 2.05) passes 0.15 m from a wall or solid",
        ),
        (
            lambda d: d["people"][0].update(path=[[1.0, 1.0], [3.0, 1.0], [3.0, 4.5]], loop=True),
            "person visitor: path segment 1 (3, 1) -> (3, 4.5) crosses a wall or solid",  # the table
        ),
        (
            lambda d: d["people"][0].update(path=[[1.0, 4.5], [1.0, 6.0]]),
            "person visitor: path segment 0 (1, 4.5) -> (1, 6): (1, 6) is outside the outline",
        ),
        (
            lambda d: d["cameras"][0].update(look_at_m=[-3.0, -3.0, 4.0]),
            "camera cam0 at (0.15, 0.15, 3.4) looking at (-3, -3, 4): sees no floor inside the outline: point it "
            "at the floor (look_at_m) from inside the walls",
        ),
        (
            lambda d: d["cameras"][0].update(
                position_m=[-1.0, 2.5, 2.0], look_at_m=[3.0, 2.5, 0.0]
            ),  # behind the wall
            "camera cam0 at (-1, 2.5, 2) looking at (3, 2.5, 0): sees no floor inside the outline",
        ),
        (
            lambda d: d.update(prior_map="nowhere.map.yaml"),
            "prior_map nowhere.map.yaml: no such file beside the world",
        ),
    ],
)
def test_a_world_that_makes_no_sense_is_refused_at_load_naming_the_item_and_the_fix(
    tmp_path, change, expected
):
    problems = _problems(_broken_world(tmp_path, change))
    assert len(problems) == 1 and problems[0].startswith(expected), problems


def test_a_world_with_wrong_types_or_bad_yaml_is_one_line_per_problem_naming_the_field(tmp_path):
    problems = _problems(
        _broken_world(tmp_path, lambda d: (d["robots"][0].update(port="eighty"), d.update(sead=1)))
    )
    assert problems == [
        "world field robots.0.port = 'eighty': Input should be a valid integer, unable to parse string as an integer",
        "unknown world field sead (did you mean seed?)",
    ]
    bad = tmp_path / "bad.yaml"
    bad.write_text("name: x\nrobots: [\n", encoding="utf-8")
    assert _problems(str(bad))[0].startswith("YAML syntax error at line 3")


def test_an_unknown_world_name_lists_the_shipped_ones():
    with pytest.raises(
        UserError, match=r"no world 'nowhere': give a shipped one \(hall, office, paper\) or a world file"
    ):
        load_world("nowhere")


@pytest.mark.parametrize("name", SHIPPED)
def test_shipped_worlds_pass_every_check(name):
    assert world_problems(load_world(name)) == []
