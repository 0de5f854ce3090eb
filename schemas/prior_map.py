"""Prior maps (`<site>.map.yaml`): the floor plan the localizer and navigator work on.

A prior map is what a real site's floor plan shows: walls and large furniture, in metres, in the site's
`map` frame (+x east/right, +y north/up, counter-clockwise angles). Small clutter is left out, so the robot's
sonar will see things the map does not have.

- `outline`: the closed polygon bounding the free space (the outer walls).
- `walls`: interior wall polylines (open; each consecutive pair of points is one wall segment).
- `obstacles`: closed polygons (furniture, pillars) the robot cannot enter.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import yaml
from pydantic import BaseModel, ConfigDict, Field

Point = tuple[float, float]


class PriorMap(BaseModel):
    """A site's floor plan."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    name: str
    outline: tuple[Point, ...] = Field(min_length=3)
    walls: tuple[tuple[Point, ...], ...] = ()
    obstacles: tuple[tuple[Point, ...], ...] = ()

    def segments(self) -> np.ndarray:
        """Every wall edge as an (N, 4) float array of x1, y1, x2, y2 in metres."""
        rows: list[tuple[float, float, float, float]] = []

        def closed(poly: tuple[Point, ...]) -> None:
            for a, b in zip(poly, poly[1:] + poly[:1], strict=True):
                rows.append((a[0], a[1], b[0], b[1]))

        closed(self.outline)
        for poly in self.obstacles:
            closed(poly)
        for line in self.walls:
            for a, b in zip(line, line[1:], strict=False):
                rows.append((a[0], a[1], b[0], b[1]))
        return np.asarray(rows, dtype=np.float64).reshape(-1, 4)

    def bounds(self) -> tuple[float, float, float, float]:
        """(xmin, ymin, xmax, ymax) of the outline, metres."""
        pts = np.asarray(self.outline)
        return float(pts[:, 0].min()), float(pts[:, 1].min()), float(pts[:, 0].max()), float(pts[:, 1].max())

    def is_free(self, xy: np.ndarray) -> np.ndarray:
        """For an (N, 2) array of points: inside the outline and outside every obstacle (walls have no area)."""
        xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
        free = points_in_polygon(xy, np.asarray(self.outline))
        for poly in self.obstacles:
            free &= ~points_in_polygon(xy, np.asarray(poly))
        return free


def points_in_polygon(xy: np.ndarray, polygon: np.ndarray) -> np.ndarray:
    """Even-odd rule point-in-polygon test for an (N, 2) array against an (M, 2) polygon."""
    x, y = xy[:, 0:1], xy[:, 1:2]
    x1, y1 = polygon[:, 0], polygon[:, 1]
    x2, y2 = np.roll(x1, -1), np.roll(y1, -1)
    crosses = (y1 > y) != (y2 > y)
    with np.errstate(divide="ignore", invalid="ignore"):
        x_at_y = x1 + (y - y1) * (x2 - x1) / (y2 - y1)
    return (crosses & (x < x_at_y)).sum(axis=1) % 2 == 1


def load_prior_map(path: str | Path) -> PriorMap:
    """Read a prior map file (YAML)."""
    with open(path, encoding="utf-8") as f:
        return PriorMap.model_validate(yaml.safe_load(f))


def save_prior_map(prior_map: PriorMap, path: str | Path) -> None:
    """Write a prior map file (YAML)."""
    data = prior_map.model_dump(mode="json")
    with open(path, "w", encoding="utf-8") as f:
        yaml.safe_dump(data, f, sort_keys=False)
