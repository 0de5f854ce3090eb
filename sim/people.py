"""People walking their paths, as pedestrians: they wait for a robot in their way, and step round it.

The *schedule* (`person_position`, a pure function of t): a person appears at `start_s` at the first point
of its path and walks the polyline at `speed_mps`. One *pass* is the whole path (for a `loop` person, the
closed polygon: path plus the segment back to the start). After each pass the person is off stage (position
None) for `pause_s`, then walks the next pass: a back-and-forth person walks the path in the opposite
direction, a looping person the same loop again. A scene without robots (the detector's evaluation) uses
the schedule as it is.

`Pedestrians` (what `sim.simulation.Simulation` steps): each person follows its schedule, delayed by the
time it has spent waiting, and offset sideways from its path while it steps round a robot. Per physics
step a person advances by speed·dt unless a robot body is in its way — within `WAIT_GAP_M` ahead (between
body edges) in the corridor it is about to walk — or the step would bring it into contact with one; then
it waits. After `SIDESTEP_AFTER_S` of waiting it steps sideways off its path (away from the robot, up to
`SIDESTEP_MAX_M`, where the floor is free) and walks on, and rejoins its path once no robot is near it.
A person still in the way after `GIVE_UP_S` goes another way: off stage until its next pass.
No randomness: the same robot motion gives the same people. With no robot near, a person is exactly where
the schedule says.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from sim.world import Person, World


def _pass_points(person: Person) -> np.ndarray:
    """The vertices of one forward pass, (N, 2) metres."""
    pts = np.asarray(person.path, dtype=np.float64)
    if person.loop:
        pts = np.vstack([pts, pts[:1]])
    return pts


def pass_duration_s(person: Person) -> float:
    """How long one pass of the person's path takes, seconds."""
    pts = _pass_points(person)
    return float(np.linalg.norm(np.diff(pts, axis=0), axis=1).sum()) / person.speed_mps


@functools.lru_cache(maxsize=256)
def _pass_geometry(person: Person) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, float]:
    """A pass's vertices, segments, segment lengths, cumulative lengths and total length (m), computed once
    per person (people are immutable)."""
    pts = _pass_points(person)
    seg = np.diff(pts, axis=0)
    seg_len = np.linalg.norm(seg, axis=1)
    cum = np.concatenate([[0.0], np.cumsum(seg_len)])
    return pts, seg, seg_len, cum, float(seg_len.sum())


def _along(
    pts: np.ndarray, seg: np.ndarray, seg_len: np.ndarray, cum: np.ndarray, dist_m: float
) -> tuple[float, float]:
    """The point `dist_m` metres along the polyline `pts` (clamped to its ends)."""
    dist_m = min(max(dist_m, 0.0), float(cum[-1]))
    i = int(np.searchsorted(cum, dist_m, side="right") - 1)
    i = min(max(i, 0), len(seg) - 1)
    frac = 0.0 if seg_len[i] == 0 else (dist_m - cum[i]) / seg_len[i]
    p = pts[i] + frac * seg[i]
    return float(p[0]), float(p[1])


def person_position(person: Person, t_s: float) -> tuple[float, float] | None:
    """Where `person` is at time `t_s` (x_m, y_m), or None while off stage (before start or pausing)."""
    pose = person_pose(person, t_s)
    return None if pose is None else (pose[0], pose[1])


def person_pose(person: Person, t_s: float) -> tuple[float, float, float] | None:
    """Where `person` is at time `t_s` and which way it walks there (x_m, y_m, heading_rad), or None while
    off stage."""
    if not math.isfinite(t_s) or t_s < person.start_s:
        return None
    pts, seg, seg_len, cum, length_m = _pass_geometry(person)
    pass_s = length_m / person.speed_mps
    cycle_s = pass_s + person.pause_s
    elapsed_s = t_s - person.start_s
    if cycle_s <= 0:
        return (*_along(pts, seg, seg_len, cum, 0.0), _heading(seg, cum, 0.0, False))
    k = math.floor(elapsed_s / cycle_s)
    within_s = elapsed_s - k * cycle_s
    if within_s > pass_s:
        return None
    dist_m = within_s * person.speed_mps
    backward = not person.loop and k % 2 == 1
    if backward:
        dist_m = length_m - dist_m
    return (*_along(pts, seg, seg_len, cum, dist_m), _heading(seg, cum, dist_m, backward))


def _heading(seg: np.ndarray, cum: np.ndarray, dist_m: float, backward: bool) -> float:
    """The walking direction (rad) at `dist_m` along the polyline: its segment's, reversed when walking
    back (at a vertex, the segment about to be walked)."""
    side = "left" if backward else "right"
    i = int(np.searchsorted(cum, min(max(dist_m, 0.0), float(cum[-1])), side=side) - 1)
    i = min(max(i, 0), len(seg) - 1)
    dx, dy = float(seg[i, 0]), float(seg[i, 1])
    return math.atan2(-dy, -dx) if backward else math.atan2(dy, dx)


def people_positions(world: World, t_s: float) -> dict[str, tuple[float, float] | None]:
    """Every person of `world` at time `t_s`: name -> (x_m, y_m), or None while off stage."""
    return {p.name: person_position(p, t_s) for p in world.people}


@dataclass
class _Walker:
    """One pedestrian's state: the schedule delayed by `delay_s`, offset sideways by `offset_m`."""

    person: Person
    delay_s: float = 0.0  # time spent waiting so far: the person is where the schedule is at t - delay_s
    offset_m: float = 0.0  # sideways off the path, + to the left of the walking direction
    goal_offset_m: float = 0.0  # where the sidestep is heading
    waited_s: float = 0.0  # how long a robot has been in the way, without a break
    xy: tuple[float, float] | None = None


class Pedestrians:
    """The world's people stepped with the robots (see the module docstring). Walls come from `clearance`,
    the distance (m) from a point to the nearest wall face (e.g. `sim.geometry.Scene.clearance_m`)."""

    WAIT_GAP_M = 0.6  # a robot body nearer than this (edge to edge) in the corridor ahead: wait
    CORRIDOR_EXTRA_M = 0.05  # the corridor ahead is the two bodies' radii plus this wide on either side
    CONTACT_GAP_M = 0.05  # never step nearer than this to a robot body
    SIDESTEP_AFTER_S = 4.0  # a robot in the way this long: step sideways off the path
    SIDESTEP_MAX_M = 0.6  # ... by at most this much
    SIDESTEP_MPS = 0.5  # sideways walking speed (stepping aside and back)
    REJOIN_GAP_M = 0.3  # back onto the path once no robot body is this near the path point
    GIVE_UP_S = 12.0  # in the way this long (no room to step round): go another way, off stage for this pass

    def __init__(self, world: World, clearance: Callable[[float, float], float]) -> None:
        self.walkers = [_Walker(p) for p in world.people]
        self._clearance = clearance
        for w in self.walkers:
            w.xy = person_position(w.person, 0.0)

    def positions(self) -> dict[str, tuple[float, float]]:
        """People on stage: name -> (x m, y m)."""
        return {w.person.name: w.xy for w in self.walkers if w.xy is not None}

    def step(self, t_next_s: float, dt_s: float, bodies: np.ndarray) -> None:
        """Advance every person by `dt_s` to sim time `t_next_s`, given the robot bodies (K, 3: x m, y m,
        radius m) where they are at the start of the step."""
        rows = [tuple(map(float, b)) for b in np.asarray(bodies, dtype=np.float64).reshape(-1, 3)]
        for w in self.walkers:
            self._step_walker(w, t_next_s, dt_s, rows)

    # ------------------------------------------------------------------------------------------ one person

    def _step_walker(
        self, w: _Walker, t_next_s: float, dt_s: float, bodies: list[tuple[float, float, float]]
    ) -> None:
        p = w.person
        nxt = person_pose(p, t_next_s - w.delay_s)
        if nxt is None:  # off stage (pausing, or the pass is over): whatever happened is forgotten
            w.xy, w.offset_m, w.goal_offset_m, w.waited_s = None, 0.0, 0.0, 0.0
            return
        if w.xy is None:  # entering the stage: not on top of a robot
            if self._gap(nxt[0], nxt[1], p.radius_m, bodies) < self.CONTACT_GAP_M:
                w.delay_s += dt_s
                return
            w.xy, w.offset_m, w.goal_offset_m, w.waited_s = (nxt[0], nxt[1]), 0.0, 0.0, 0.0
            return
        offset = self._next_offset(w, nxt, bodies, dt_s)
        cand = self._at(nxt, offset)
        if not self._in_way(w.xy, nxt[2], p.radius_m, bodies) and self._may_move(
            w.xy, cand, p.radius_m, bodies, offset
        ):
            w.xy, w.offset_m, w.waited_s = cand, offset, 0.0
            return
        # Wait: the schedule stands still; after a while step sideways where the floor is free.
        w.delay_s += dt_s
        w.waited_s += dt_s
        if w.waited_s >= self.GIVE_UP_S:
            w.delay_s = (
                t_next_s - _pass_end_s(p, t_next_s - w.delay_s) - 1e-6
            )  # the schedule jumps to the pause
            w.xy, w.offset_m, w.goal_offset_m, w.waited_s = None, 0.0, 0.0, 0.0
            return
        here = person_pose(p, t_next_s - w.delay_s)
        if here is None:
            return
        if w.waited_s >= self.SIDESTEP_AFTER_S and w.goal_offset_m == w.offset_m:
            w.goal_offset_m = self._sidestep(here, w.offset_m, p.radius_m, bodies)
        offset = _toward(w.offset_m, w.goal_offset_m, self.SIDESTEP_MPS * dt_s)
        cand = self._at(here, offset)
        if offset != w.offset_m and self._may_move(w.xy, cand, p.radius_m, bodies, offset):
            w.xy, w.offset_m = cand, offset

    def _next_offset(
        self,
        w: _Walker,
        nxt: tuple[float, float, float],
        bodies: list[tuple[float, float, float]],
        dt_s: float,
    ) -> float:
        """The sideways offset for the next step: toward the sidestep's goal, or back to the path once no
        robot is near the path point."""
        if (
            w.goal_offset_m != 0.0
            and w.offset_m == w.goal_offset_m
            and self._gap(nxt[0], nxt[1], w.person.radius_m, bodies) >= self.REJOIN_GAP_M
        ):
            w.goal_offset_m = 0.0
        return _toward(w.offset_m, w.goal_offset_m, self.SIDESTEP_MPS * dt_s)

    def _sidestep(
        self,
        here: tuple[float, float, float],
        offset_m: float,
        radius_m: float,
        bodies: list[tuple[float, float, float]],
    ) -> float:
        """The offset to step to: away from the robot in the way first, as far as clears it (at most
        `SIDESTEP_MAX_M`) along free floor; the current offset when neither side is free."""
        x, y, h = here
        nx, ny = -math.sin(h), math.cos(h)
        rx, ry, rr = self._blocker(here, offset_m, radius_m, bodies)
        lateral = (rx - x) * nx + (ry - y) * ny  # the robot's offset from the path, + to the left
        first = -1.0 if lateral > 0 else 1.0
        for side in (first, -first):
            need = min(self.SIDESTEP_MAX_M, max(0.0, radius_m + rr + 2 * self.CONTACT_GAP_M + side * lateral))
            free = 0.0
            for k in range(1, 13):
                d = need * k / 12
                if self._clearance(x + side * d * nx, y + side * d * ny) < radius_m + 0.02:
                    break
                free = d
            if free >= need - 1e-9 and need > 0:
                return side * need
        return offset_m

    def _blocker(
        self,
        here: tuple[float, float, float],
        offset_m: float,
        radius_m: float,
        bodies: list[tuple[float, float, float]],
    ) -> tuple[float, float, float]:
        """The robot body nearest the person."""
        x, y = self._at(here, offset_m)
        return min(bodies, key=lambda b: math.hypot(b[0] - x, b[1] - y) - b[2])

    # ------------------------------------------------------------------------------------------ geometry

    @staticmethod
    def _at(pose: tuple[float, float, float], offset_m: float) -> tuple[float, float]:
        x, y, h = pose
        if offset_m == 0.0:
            return x, y
        return x - offset_m * math.sin(h), y + offset_m * math.cos(h)

    @staticmethod
    def _gap(x: float, y: float, radius_m: float, bodies: list[tuple[float, float, float]]) -> float:
        """Edge-to-edge distance from a person at (x, y) to the nearest robot body (inf if none)."""
        return min((math.hypot(bx - x, by - y) - br - radius_m for bx, by, br in bodies), default=math.inf)

    def _in_way(
        self,
        xy: tuple[float, float],
        heading_rad: float,
        radius_m: float,
        bodies: list[tuple[float, float, float]],
    ) -> bool:
        """A robot body within `WAIT_GAP_M` ahead, in the corridor the person is about to walk."""
        ux, uy = math.cos(heading_rad), math.sin(heading_rad)
        for bx, by, br in bodies:
            dx, dy = bx - xy[0], by - xy[1]
            if math.hypot(dx, dy) - br - radius_m >= self.WAIT_GAP_M:
                continue
            along, across = dx * ux + dy * uy, -dx * uy + dy * ux
            if along > 0 and abs(across) < br + radius_m + self.CORRIDOR_EXTRA_M:
                return True
        return False

    def _may_move(
        self,
        old: tuple[float, float],
        new: tuple[float, float],
        radius_m: float,
        bodies: list[tuple[float, float, float]],
        offset_m: float,
    ) -> bool:
        """A step is allowed unless it closes in on a robot body nearer than `CONTACT_GAP_M`, or leaves the
        path into a wall."""
        for bx, by, br in bodies:
            g_new = math.hypot(bx - new[0], by - new[1]) - br - radius_m
            if g_new < self.CONTACT_GAP_M and g_new < math.hypot(bx - old[0], by - old[1]) - br - radius_m:
                return False
        return offset_m == 0.0 or self._clearance(new[0], new[1]) >= radius_m


def _pass_end_s(person: Person, t_s: float) -> float:
    """The end (on the schedule) of the pass `person` walks at schedule time `t_s`."""
    cycle_s = pass_duration_s(person) + person.pause_s
    k = math.floor((t_s - person.start_s) / cycle_s) if cycle_s > 0 else 0
    return person.start_s + k * cycle_s + pass_duration_s(person)


def _toward(value: float, goal: float, step: float) -> float:
    """`value` moved toward `goal` by at most `step`."""
    if abs(goal - value) <= step:
        return goal
    return value + math.copysign(step, goal - value)
