"""2-D geometry the simulated robot needs: the world's wall faces as segments, ray casting, clearance.

Everything is vectorized numpy on (N, 4) segment arrays `x1, y1, x2, y2` (metres) and (K, 3) circle arrays
`x, y, r` (people).
"""

from __future__ import annotations

import numpy as np

from sim.world import World

_EPS = 1e-12


def closed_edges(polygon: np.ndarray) -> np.ndarray:
    """The edges of a closed polygon (M, 2) as an (M, 4) segment array."""
    polygon = np.asarray(polygon, dtype=np.float64).reshape(-1, 2)
    return np.hstack([polygon, np.roll(polygon, -1, axis=0)])


def thick_wall_faces(points: np.ndarray, thickness_m: float) -> np.ndarray:
    """The faces of a polyline wall of the given thickness: each piece becomes a thin rectangle (4 edges)."""
    points = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    faces = []
    half = thickness_m / 2
    for a, b in zip(points[:-1], points[1:], strict=True):
        d = b - a
        length = float(np.hypot(*d))
        if length < _EPS:
            continue
        n = np.array([-d[1], d[0]]) / length * half
        faces.append(closed_edges(np.array([a + n, b + n, b - n, a - n])))
    return np.vstack(faces) if faces else np.zeros((0, 4))


def world_segments(world: World, include_clutter: bool = True) -> np.ndarray:
    """Every physical face in the world as segments: outline, thick interior walls, all solids."""
    parts = [closed_edges(np.asarray(world.outline))]
    for wall in world.walls:
        parts.append(thick_wall_faces(np.asarray(wall.points), wall.thickness_m))
    for solid in world.solids:
        if include_clutter or solid.in_prior_map:
            parts.append(closed_edges(np.asarray(solid.polygon)))
    return np.vstack(parts)


def ray_cast(
    origins: np.ndarray, directions: np.ndarray, segments: np.ndarray, circles: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """First hit of each ray: (distance_m (M,), cos_incidence (M,)); distance is inf where nothing is hit.

    `origins` and unit `directions` are (M, 2). `cos_incidence` is |cos| of the angle between the ray and the
    surface normal at the hit (1 = head-on, 0 = grazing).
    """
    ox, oy = origins[:, 0:1], origins[:, 1:2]
    dx, dy = directions[:, 0:1], directions[:, 1:2]
    ax, ay = segments[:, 0], segments[:, 1]
    ex, ey = segments[:, 2] - ax, segments[:, 3] - ay
    denom = dx * ey - dy * ex  # (M, N)
    wx, wy = ax - ox, ay - oy
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (wx * ey - wy * ex) / denom
        u = (wx * dy - wy * dx) / denom
    valid = (np.abs(denom) > _EPS) & (t > 1e-9) & (u >= 0.0) & (u <= 1.0)
    t = np.where(valid, t, np.inf)
    best = np.argmin(t, axis=1) if t.shape[1] else np.zeros(len(origins), dtype=int)
    rows = np.arange(len(origins))
    dist = t[rows, best] if t.shape[1] else np.full(len(origins), np.inf)
    seg_len = np.hypot(ex, ey)
    with np.errstate(divide="ignore", invalid="ignore"):
        cos_inc = np.abs(denom[rows, best]) / seg_len[best] if t.shape[1] else np.zeros(len(origins))
    if circles is not None and len(circles):
        cx, cy, cr = circles[:, 0], circles[:, 1], circles[:, 2]
        px, py = ox - cx, oy - cy  # (M, K)
        b = px * dx + py * dy
        c = px * px + py * py - cr * cr
        disc = b * b - c
        with np.errstate(invalid="ignore"):
            root = np.sqrt(disc)
        tc = -b - root
        tc = np.where((disc >= 0) & (tc > 1e-9), tc, np.inf)
        kbest = np.argmin(tc, axis=1)
        cdist = tc[rows, kbest]
        closer = cdist < dist
        if closer.any():
            hx = ox[:, 0] + cdist * dx[:, 0] - cx[kbest]
            hy = oy[:, 0] + cdist * dy[:, 0] - cy[kbest]
            with np.errstate(invalid="ignore", divide="ignore"):
                ccos = np.abs(hx * dx[:, 0] + hy * dy[:, 0]) / cr[kbest]
            dist = np.where(closer, cdist, dist)
            cos_inc = np.where(closer, ccos, cos_inc)
    return dist, np.nan_to_num(cos_inc)


def point_clearance_m(
    x_m: float, y_m: float, segments: np.ndarray, circles: np.ndarray | None = None
) -> float:
    """Distance from a point to the nearest segment or circle surface (negative inside a circle)."""
    ax, ay = segments[:, 0], segments[:, 1]
    ex, ey = segments[:, 2] - ax, segments[:, 3] - ay
    len2 = ex * ex + ey * ey
    with np.errstate(divide="ignore", invalid="ignore"):
        s = np.clip(((x_m - ax) * ex + (y_m - ay) * ey) / len2, 0.0, 1.0)
    s = np.nan_to_num(s)
    best = float(np.min(np.hypot(ax + s * ex - x_m, ay + s * ey - y_m))) if len(segments) else np.inf
    if circles is not None and len(circles):
        best = min(best, float(np.min(np.hypot(circles[:, 0] - x_m, circles[:, 1] - y_m) - circles[:, 2])))
    return best


def points_in_any_polygon(xy: np.ndarray, polygons: list[np.ndarray]) -> np.ndarray:
    """For (N, 2) points: inside at least one of the polygons (even-odd rule)."""
    from schemas.prior_map import points_in_polygon

    xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
    inside = np.zeros(len(xy), dtype=bool)
    for poly in polygons:
        inside |= points_in_polygon(xy, np.asarray(poly, dtype=np.float64))
    return inside
