"""A Pioneer sonar ring: every transducer of the robot model at its real position and heading.

Timing model (what `SonarRing.fire` simulates): each sonar array (front = units 0-7, rear = 8-15) has its own
board that fires ONE transducer every `cycle_ms` (ARCOS default 40 ms), going round the array in index order;
the arrays fire in parallel. So each transducer is refreshed every 8 × 40 = 320 ms and each 100 ms SIP carries
the 2-3 readings per array that are new since the previous SIP.

Echo model for one firing: `rays` rays spread evenly over the beam cone (the model's `sonar_cone_rad`, 25°) are
cast from the transducer against every wall face, solid and person. A ray whose surface is hit at an
incidence beyond `max_incidence_rad` reflects away (specular) and returns nothing; the reading is the nearest
returning ray, or the maximum range if none returns. Then Gaussian noise (absolute + relative), a small chance
of a lost echo (maximum range) and of crosstalk (a random short reading), clamped to [min, max] range.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from schemas.robot_model import RobotModel, SonarUnit
from sim.geometry import Scene
from sim.world import SonarBehaviour


@dataclass(frozen=True)
class SonarReading:
    """One sonar firing: transducer number, measured range and the sim time it fired."""

    index: int
    range_m: float
    t_s: float


class SonarRing:
    """Fires a robot model's sonars in sequence and measures ranges in a world."""

    def __init__(self, model: RobotModel, behaviour: SonarBehaviour, rng: np.random.Generator) -> None:
        self.model = model
        self.behaviour = behaviour
        self.rng = rng
        self.cycle_s = behaviour.cycle_ms / 1000.0
        units = sorted(model.sonars, key=lambda u: u.index)
        groups: dict[int, list[SonarUnit]] = {}
        for unit in units:
            groups.setdefault(unit.index // 8, []).append(unit)
        self.arrays: list[list[SonarUnit]] = [groups[k] for k in sorted(groups)]
        self._next_in_array = [0] * len(self.arrays)
        self._next_fire_t_s = self.cycle_s
        self._row = {u.index: i for i, u in enumerate(units)}
        self._ux = np.array([u.x_m for u in units])
        self._uy = np.array([u.y_m for u in units])
        self._heading = np.array([u.heading_rad for u in units])
        half = model.sonar_cone_rad / 2
        self._ray_offsets_rad = (
            np.linspace(-half, half, behaviour.rays) if behaviour.rays > 1 else np.zeros(1, dtype=np.float64)
        )
        self._cos_max_incidence = math.cos(behaviour.max_incidence_rad)

    def reset_schedule(self, t_s: float) -> None:
        """Restart the firing sequence at unit 0 of each array, first firing one cycle after `t_s`."""
        self._next_in_array = [0] * len(self.arrays)
        self._next_fire_t_s = t_s + self.cycle_s

    def fire(
        self,
        t_s: float,
        pose: tuple[float, float, float],
        scene: Scene,
        circles: np.ndarray | None,
    ) -> list[SonarReading]:
        """All firings due up to sim time `t_s`, measured from `pose` (x m, y m, theta rad)."""
        due: list[tuple[SonarUnit, float]] = []
        while self._next_fire_t_s <= t_s + 1e-9:
            for a, array in enumerate(self.arrays):
                due.append((array[self._next_in_array[a]], self._next_fire_t_s))
                self._next_in_array[a] = (self._next_in_array[a] + 1) % len(array)
            self._next_fire_t_s += self.cycle_s
        if not due:
            return []
        ranges = self.measure([u for u, _ in due], pose, scene, circles)
        return [SonarReading(u.index, float(r), t) for (u, t), r in zip(due, ranges, strict=True)]

    def measure(
        self,
        units: list[SonarUnit],
        pose: tuple[float, float, float],
        scene: Scene,
        circles: np.ndarray | None,
        noisy: bool = True,
    ) -> np.ndarray:
        """Ranges (m) the given transducers read from `pose`; `noisy=False` gives the noise-free echo."""
        x, y, th = pose
        c, s = math.cos(th), math.sin(th)
        rows = [self._row[u.index] for u in units]
        ux, uy, heading = self._ux[rows], self._uy[rows], self._heading[rows] + th
        k = len(self._ray_offsets_rad)
        angles = (heading[:, None] + self._ray_offsets_rad[None, :]).ravel()
        origins = np.empty((len(angles), 2))
        origins[:, 0] = np.repeat(x + c * ux - s * uy, k)
        origins[:, 1] = np.repeat(y + s * ux + c * uy, k)
        dirs = np.empty((len(angles), 2))
        dirs[:, 0] = np.cos(angles)
        dirs[:, 1] = np.sin(angles)
        dist, cos_inc = scene.local(x, y).ray_cast(origins, dirs, circles)
        dist = np.where(cos_inc >= self._cos_max_incidence, dist, np.inf).reshape(len(units), k)
        echo = dist.min(axis=1)
        max_r, min_r = self.model.sonar_max_range_m, self.model.sonar_min_range_m
        if noisy:
            b = self.behaviour
            n = len(units)
            draws = self.rng.random((3, n))
            echo = echo + self.rng.normal(0.0, 1.0, n) * (b.sigma_m + b.sigma_rel * np.minimum(echo, max_r))
            echo = np.where(draws[0] < b.p_max_range, np.inf, echo)
            echo = np.where(draws[1] < b.p_short, min_r + draws[2] * (max_r - min_r), echo)
        return np.clip(np.where(np.isfinite(echo), echo, max_r), min_r, max_r)
