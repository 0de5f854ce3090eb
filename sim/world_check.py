"""What a world must mean beyond its types, checked when it is loaded: each problem one line naming the item
and the fix.

- every robot starts in free space (inside the outline, off every solid, its body clear of every wall and
  solid) and clear of the other robots' bodies;
- every person's path (with the segment back to its start for a looping one) stays inside the outline and
  clear of every wall and solid by the person's radius;
- robot ids, robot ports, camera ids and people's names are unique, and no robot listens on the cameras'
  MJPEG port;
- every camera sees some floor: a pixel whose ray meets the floor inside the outline, off the solids and
  not hidden by a wall or solid;
- the prior map file is where the world says.
"""

from __future__ import annotations

import itertools
import math
from collections import Counter
from pathlib import Path

import cv2
import numpy as np

from schemas.prior_map import points_in_polygon
from schemas.robot_model import robot_model
from sim.geometry import Scene, world_segments
from sim.world import WORLDS_DIR, CameraSpec, World

#: Pixels sampled across each camera's image (columns, rows) to find the floor it sees.
CAMERA_SAMPLES = (32, 24)


def world_problems(world: World) -> list[str]:
    """One line per thing the world gets wrong (empty when it makes sense)."""
    problems = _duplicates(world)
    scene = Scene(world_segments(world, include_clutter=True))
    problems += _robot_problems(world, scene)
    problems += [line for person in world.people if (line := _path_problem(world, scene, person))]
    problems += [line for cam in world.cameras if (line := _camera_problem(world, cam))]
    base = Path(world.source_path).parent if world.source_path else WORLDS_DIR
    if not (base / world.prior_map).is_file():
        problems.append(
            f"prior_map {world.prior_map}: no such file beside the world ({base}): give the map file's path, "
            "relative to the world file"
        )
    return problems


def body_fits(world: World, scene: Scene, x_m: float, y_m: float, radius_m: float) -> str | None:
    """Why a round body of `radius_m` does not fit at (x, y) — outside the outline, inside a solid, too near
    a wall or solid — or None when it fits (`scene`: the world's faces, clutter included)."""
    point = np.array([[x_m, y_m]])
    if not points_in_polygon(point, np.asarray(world.outline))[0]:
        return "is outside the outline"
    for i, solid in enumerate(world.solids):
        if points_in_polygon(point, np.asarray(solid.polygon))[0]:
            return f"is inside solid {i} (the one at {_point(solid.polygon[0])})"
    clearance = scene.clearance_m(x_m, y_m)
    if clearance < radius_m:
        return f"is {clearance:.2f} m from a wall or solid; the body needs {radius_m:.2f} m"
    return None


def _duplicates(world: World) -> list[str]:
    problems = []
    for what, values, fix in (
        ("robot id", [r.id for r in world.robots], "give each robot its own id"),
        ("camera id", [c.id for c in world.cameras], "give each camera its own id"),
        ("person name", [p.name for p in world.people], "give each person its own name"),
    ):
        for value, n in Counter(values).items():
            if n > 1:
                problems.append(f"{what} {value!r} is used {n} times: {fix}")
    by_port: dict[int, list[str]] = {}
    for r in world.robots:
        by_port.setdefault(r.port, []).append(f"robot {r.id}")
    if world.cameras:
        by_port.setdefault(world.http_port, []).append("the cameras' http_port")
    for port, users in by_port.items():
        if len(users) > 1:
            problems.append(f"port {port} is taken by {' and '.join(users)}: give each its own port")
    return problems


def _robot_problems(world: World, scene: Scene) -> list[str]:
    problems = []
    radius: dict[str, float] = {}
    for spec in world.robots:
        try:
            radius[spec.id] = robot_model(spec.model).radius_m
        except FileNotFoundError as exc:
            problems.append(f"robot {spec.id}: model: {exc}")
            continue
        x, y = spec.start[0], spec.start[1]
        why = body_fits(world, scene, x, y, radius[spec.id])
        if why:
            problems.append(
                f"robot {spec.id}: start {_point((x, y))} {why}: move it to free floor, at least "
                f"{radius[spec.id]:.2f} m from every wall and solid"
            )
    for a, b in itertools.combinations([r for r in world.robots if r.id in radius], 2):
        gap = math.hypot(a.start[0] - b.start[0], a.start[1] - b.start[1])
        need = radius[a.id] + radius[b.id]
        if gap < need:
            problems.append(
                f"robots {a.id} and {b.id}: starts {gap:.2f} m apart; their bodies need {need:.2f} m: move one"
            )
    return problems


def _path_problem(world: World, scene: Scene, person) -> str | None:  # noqa: ANN001 - sim.world.Person
    pts = np.asarray(person.path, dtype=np.float64)
    if person.loop:
        pts = np.vstack([pts, pts[:1]])
    for i, (a, b) in enumerate(itertools.pairwise(pts)):
        where = f"person {person.name}: path segment {i} {_point(a)} -> {_point(b)}"
        fix = f"move the path at least {person.radius_m:g} m (the person's radius) away from walls and solids"
        for p in (a, b):
            why = body_fits(world, scene, float(p[0]), float(p[1]), 0.0)
            if why:
                return f"{where}: {_point(p)} {why}: {fix}"
        gap = _segment_clearance_m(a, b, scene.segments)
        if gap < person.radius_m:
            crossing = (
                "crosses a wall or solid" if gap <= 1e-9 else f"passes {gap:.2f} m from a wall or solid"
            )
            return f"{where} {crossing}: {fix}"
    return None


def _segment_clearance_m(a: np.ndarray, b: np.ndarray, faces: np.ndarray) -> float:
    """The least distance between the segment a-b and any of the (N, 4) faces (0 where they cross)."""
    if not len(faces):
        return math.inf
    c, d = faces[:, 0:2], faces[:, 2:4]
    ab, cd = b - a, d - c

    def cross(u: np.ndarray, v: np.ndarray) -> np.ndarray:
        return u[..., 0] * v[..., 1] - u[..., 1] * v[..., 0]

    d1, d2 = cross(cd, a - c), cross(cd, b - c)
    d3, d4 = cross(ab[None, :], c - a), cross(ab[None, :], d - a)
    crossing = (d1 * d2 < 0) & (d3 * d4 < 0)
    if crossing.any():
        return 0.0
    best = min(
        _point_segments_m(a, c, d).min(),
        _point_segments_m(b, c, d).min(),
        _point_segments_m(c, a[None, :], b[None, :]).min(),
        _point_segments_m(d, a[None, :], b[None, :]).min(),
    )
    return float(best)


def _point_segments_m(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Distances from point(s) `p` to the segments a-b (broadcast)."""
    e = b - a
    len2 = np.maximum((e * e).sum(axis=-1), 1e-18)
    s = np.clip(((p - a) * e).sum(axis=-1) / len2, 0.0, 1.0)
    return np.linalg.norm(p - (a + s[..., None] * e), axis=-1)


def _camera_problem(world: World, cam: CameraSpec) -> str | None:
    eye = np.asarray(cam.position_m, dtype=np.float64)
    where = f"camera {cam.id} at {_point(cam.position_m)}"
    if np.allclose(eye, np.asarray(cam.look_at_m, dtype=np.float64)):
        return f"{where}: look_at_m is its own position: give a point on the floor it looks at"
    if eye[2] <= 0:
        return f"{where}: is at or below the floor (z {eye[2]:g} m): mount it above the floor"
    if not _sees_floor(world, cam):
        return (
            f"{where} looking at {_point(cam.look_at_m)}: sees no floor inside the outline: point it at "
            "the floor (look_at_m) from inside the walls"
        )
    return None


def _sees_floor(world: World, cam: CameraSpec) -> bool:
    """Whether some sampled pixel's ray meets the floor inside the outline, off the solids, unhidden."""
    cols, rows = CAMERA_SAMPLES
    u, v = np.meshgrid(np.linspace(0, cam.width - 1, cols), np.linspace(0, cam.height - 1, rows))
    pixels = np.column_stack([u.ravel(), v.ravel()]).reshape(-1, 1, 2)
    normalized = cv2.undistortPoints(pixels, cam.camera_matrix(), np.asarray(cam.distortion)).reshape(-1, 2)
    rotation, _ = cam.world_to_camera()
    rays = np.column_stack([normalized, np.ones(len(normalized))]) @ rotation  # R.T @ each ray
    eye = np.asarray(cam.position_m, dtype=np.float64)
    down = rays[:, 2] < -1e-9
    if not down.any():
        return False
    t = -eye[2] / rays[down, 2]
    floor = eye[:2] + t[:, None] * rays[down, :2]
    free = points_in_polygon(floor, np.asarray(world.outline))
    for solid in world.solids:
        free &= ~points_in_polygon(floor, np.asarray(solid.polygon))
    return bool((free & ~_hidden(world, eye, floor)).any())


def _hidden(world: World, eye: np.ndarray, floor: np.ndarray) -> np.ndarray:
    """For floor points: whether a wall, the outline or a solid stands between them and the eye (a face
    hides a point when the sight line crosses it below the face's height)."""
    faces: list[tuple[np.ndarray, np.ndarray, float]] = []

    def closed(polygon: tuple, height_m: float) -> None:
        p = np.asarray(polygon, dtype=np.float64)
        faces.extend((a, b, height_m) for a, b in zip(p, np.roll(p, -1, axis=0), strict=True))

    closed(world.outline, world.outline_height_m)
    for wall in world.walls:
        p = np.asarray(wall.points, dtype=np.float64)
        faces.extend((a, b, wall.height_m) for a, b in itertools.pairwise(p))
    for solid in world.solids:
        closed(solid.polygon, solid.height_m)
    hidden = np.zeros(len(floor), dtype=bool)
    sight = floor - eye[:2]
    for a, b, height_m in faces:
        e = b - a
        denom = sight[:, 0] * e[1] - sight[:, 1] * e[0]
        w = a - eye[:2]
        with np.errstate(divide="ignore", invalid="ignore"):
            s = (w[0] * e[1] - w[1] * e[0]) / denom  # along the sight line: 0 the camera, 1 the floor point
            f = (w[0] * sight[:, 1] - w[1] * sight[:, 0]) / denom  # along the face
        crosses = (s > 1e-6) & (s < 1 - 1e-3) & (f >= 0) & (f <= 1)
        hidden |= crosses & (eye[2] * (1 - s) < height_m)
    return hidden


def _point(p) -> str:  # noqa: ANN001 - a sequence of coordinates
    return "(" + ", ".join(f"{float(c):g}" for c in p) + ")"
