"""What a fixed camera of the simulated site sees: a ray-cast static scene plus ray-cast moving bodies.

Per camera, once: every pixel's viewing ray is found by inverting the lens model (OpenCV pinhole + k1 k2 p1
p2 k3) and cast against the floor (textured, tiled, marked, with height bumps), the outline walls, interior
walls and solids; colours are supersampled, shaded by a directional light and darkened by the static
shadows. That yields the static image, its depth map (distance along the ray, m) and the floor point each
pixel sees. Per frame, only the moving bodies are intersected with the rays of their on-image bounding box
(the robot as a box, people as a cylinder plus a head), depth-tested against the static scene, and their
shadows are cast from the floor points towards the light; then the global gain (drift and flicker) and
sensor noise are applied. Because both the static scene and the bodies use the same per-pixel rays, what
is drawn is exactly where `ground_to_pixel` (cv2.projectPoints through the same model) says it is.
"""

from __future__ import annotations

import math
import time
import zlib
from collections import OrderedDict
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace

import cv2
import numpy as np

from schemas.robot_model import RobotModel, robot_model
from sim import camera_bodies as bodies
from sim.world import CameraSpec, World

CEILING_BGR = np.array([72.0, 72.0, 76.0])
SKIRTING_M = 0.08
TILE_LINE_M = 0.012
NOISE_PAD_PX = 32
NOISE_BANK = 4
NOISE_OFFSET = 64  # noise beyond ±64 grey levels is clipped
HEAD_RADIUS_M = 0.11
SHADE_MIN = 0.55  # share of a colour lit by ambient light alone; the rest is the directional light


@dataclass(frozen=True)
class RobotBody:
    """A robot as the camera sees it: its model's body at a true pose (map frame, m, rad)."""

    robot_id: str
    model: RobotModel
    x_m: float
    y_m: float
    theta_rad: float
    color_bgr: tuple[int, int, int]


@dataclass(frozen=True)
class Render:
    """One frame: the 8-bit image and its ground truth.

    `labels`: 0 background, 1..99 robot index + 1, 100 + k person k of `world.people` (true foreground).
    `shadow_mask`: floor pixels darkened by a moving body's cast shadow (not foreground).
    """

    image_bgr: np.ndarray
    labels: np.ndarray
    shadow_mask: np.ndarray
    t_s: float
    gain: float


STATIC_CACHE_SIZE = 8  # static scenes kept per process (about 12 MB each at 640 x 480)
_STATIC_CACHE: OrderedDict[tuple, dict[str, np.ndarray]] = OrderedDict()
_STATIC_FIELDS = (
    "static_bgr",
    "_static_dark",
    "_static_blurred",
    "depth_m",
    "floor_mask",
    "valid_mask",
    "_rx",
    "_ry",
    "_rz",
    "_fx",
    "_fy",
    "_fz",
)

# ---------------------------------------------------------------------------------------------------------
# Lens model


def _valid_radius(dist: np.ndarray) -> float:
    """The largest undistorted normalized radius where the radial distortion is still monotonic."""
    k1, k2, _, _, k3 = dist
    r = np.linspace(0.0, 6.0, 60001)
    slope = 1 + 3 * k1 * r**2 + 5 * k2 * r**4 + 7 * k3 * r**6
    bad = np.nonzero(slope <= 0.05)[0]
    return float(r[bad[0]] * 0.98) if len(bad) else 6.0


def _distort(xn: np.ndarray, yn: np.ndarray, dist: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """OpenCV's distortion of normalized coordinates."""
    k1, k2, p1, p2, k3 = dist
    r2 = xn * xn + yn * yn
    radial = 1 + r2 * (k1 + r2 * (k2 + r2 * k3))
    xd = xn * radial + 2 * p1 * xn * yn + p2 * (r2 + 2 * xn * xn)
    yd = yn * radial + p1 * (r2 + 2 * yn * yn) + 2 * p2 * xn * yn
    return xd, yd


# ---------------------------------------------------------------------------------------------------------
# Static geometry: planar faces


@dataclass(frozen=True)
class _Face:
    """A planar polygon: p0 + s·e1 + w·e2 for (s, w) inside `poly` (or the rectangle [0,a]×[0,b])."""

    p0: np.ndarray
    e1: np.ndarray
    e2: np.ndarray
    normal: np.ndarray
    size: tuple[float, float] | None  # rectangle (a, b), else polygon
    poly: np.ndarray | None
    color: np.ndarray
    skirting: bool
    outward: np.ndarray | None = None  # faces of closed solids: only seen from this side

    def corners(self) -> np.ndarray:
        """The face's outline in world coordinates, (M, 3)."""
        local = (
            np.array([[0, 0], [self.size[0], 0], [*self.size], [0, self.size[1]]]) if self.size else self.poly
        )
        return self.p0 + local[:, :1] * self.e1 + local[:, 1:2] * self.e2


def _vertical_face(a: np.ndarray, b: np.ndarray, height_m: float, color, skirting: bool) -> _Face | None:
    d = np.asarray(b, float) - np.asarray(a, float)
    length = float(np.hypot(*d))
    if length < 1e-9:
        return None
    e1 = np.array([d[0] / length, d[1] / length, 0.0])
    return _Face(
        p0=np.array([a[0], a[1], 0.0]),
        e1=e1,
        e2=np.array([0.0, 0.0, 1.0]),
        normal=np.array([-e1[1], e1[0], 0.0]),
        size=(length, height_m),
        poly=None,
        color=np.asarray(color, float),
        skirting=skirting,
    )


def _prism_faces(polygon: np.ndarray, height_m: float, color, skirting: bool) -> list[_Face]:
    """Side faces and top of a polygon extruded from the floor to `height_m`."""
    faces = []
    x, y = polygon[:, 0], polygon[:, 1]
    ccw = float(np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y)) > 0  # then each edge's left normal points in
    for i in range(len(polygon)):
        f = _vertical_face(polygon[i], polygon[(i + 1) % len(polygon)], height_m, color, skirting)
        if f is not None:
            faces.append(replace(f, outward=-f.normal if ccw else f.normal))
    faces.append(
        _Face(
            p0=np.array([0.0, 0.0, height_m]),
            e1=np.array([1.0, 0.0, 0.0]),
            e2=np.array([0.0, 1.0, 0.0]),
            normal=np.array([0.0, 0.0, 1.0]),
            size=None,
            poly=np.asarray(polygon, float),
            color=np.asarray(color, float),
            skirting=False,
            outward=np.array([0.0, 0.0, 1.0]),
        )
    )
    return faces


def _wall_box(a, b, thickness_m: float) -> np.ndarray | None:
    """The footprint of a wall segment of some thickness (extended by half of it at both ends)."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    d = b - a
    length = float(np.hypot(*d))
    if length < 1e-9:
        return None
    u = d / length
    n = np.array([-u[1], u[0]]) * thickness_m / 2
    a, b = a - u * thickness_m / 2, b + u * thickness_m / 2
    return np.array([a - n, b - n, b + n, a + n])


def _static_faces(world: World) -> list[_Face]:
    faces: list[_Face] = []
    outline = np.asarray(world.outline, float)
    for i in range(len(outline)):
        f = _vertical_face(
            outline[i], outline[(i + 1) % len(outline)], world.outline_height_m, world.outline_color_bgr, True
        )
        if f is not None:
            faces.append(f)
    for wall in world.walls:
        for a, b in zip(wall.points[:-1], wall.points[1:], strict=True):
            box = _wall_box(a, b, wall.thickness_m)
            if box is not None:
                faces += _prism_faces(box, wall.height_m, wall.color_bgr, True)
    for solid in world.solids:
        faces += _prism_faces(np.asarray(solid.polygon, float), solid.height_m, solid.color_bgr, False)
    return faces


def _shadow_footprints(world: World, shift_per_m: np.ndarray) -> list[np.ndarray]:
    """Ground polygons shadowed by the static scene (flat-floor approximation)."""
    polys: list[np.ndarray] = []

    def swept(poly: np.ndarray, height_m: float, filled: bool) -> None:
        s = shift_per_m * height_m
        for i in range(len(poly)):
            a, b = poly[i], poly[(i + 1) % len(poly)]
            polys.append(np.array([a, b, b + s, a + s]))
        if filled:
            polys.append(poly)
            polys.append(poly + s)

    swept(np.asarray(world.outline, float), world.outline_height_m, False)
    for wall in world.walls:
        for a, b in zip(wall.points[:-1], wall.points[1:], strict=True):
            box = _wall_box(a, b, wall.thickness_m)
            if box is not None:
                swept(box, wall.height_m, True)
    for solid in world.solids:
        swept(np.asarray(solid.polygon, float), solid.height_m, True)
    return polys


def _sample(img: np.ndarray, mx: np.ndarray, my: np.ndarray, border: int) -> np.ndarray:
    """Bilinear samples of `img` at map coordinates of any shape (cv2.remap needs 2-D maps < 32767)."""
    shape = np.shape(mx)
    n = int(np.prod(shape))
    cols = 1024
    rows = -(-n // cols)
    pad = rows * cols - n
    fx = np.concatenate([np.ravel(mx).astype(np.float32), np.zeros(pad, np.float32)]).reshape(rows, cols)
    fy = np.concatenate([np.ravel(my).astype(np.float32), np.zeros(pad, np.float32)]).reshape(rows, cols)
    out = cv2.remap(img, fx, fy, cv2.INTER_LINEAR, borderMode=border)
    return out.reshape(rows * cols, *img.shape[2:])[:n].reshape(*shape, *img.shape[2:])


def _in_polygon(s: np.ndarray, w: np.ndarray, poly: np.ndarray) -> np.ndarray:
    """Even-odd point-in-polygon test for arrays of points."""
    inside = np.zeros(s.shape, dtype=bool)
    n = len(poly)
    for i in range(n):
        x1, y1 = poly[i]
        x2, y2 = poly[(i + 1) % n]
        if y1 == y2:
            continue
        crosses = (y1 > w) != (y2 > w)
        x_at = x1 + (w - y1) * (x2 - x1) / (y2 - y1)
        inside ^= crosses & (s < x_at)
    return inside


# ---------------------------------------------------------------------------------------------------------


class CameraRenderer:
    """Renders one camera of a world. Build once per camera (the static scene is cast here), render often."""

    def __init__(self, world: World, spec: CameraSpec, seed: int = 0, supersample: int = 2) -> None:
        """Cast the static scene of `world` as `spec` sees it; `supersample`² rays per pixel for its colour."""
        self.world = world
        self.spec = spec
        self.width, self.height = spec.width, spec.height
        self.K = spec.camera_matrix()
        self.dist = np.asarray(spec.distortion, dtype=np.float64)
        self.R, self.t = spec.world_to_camera()
        self.rvec = cv2.Rodrigues(self.R)[0]
        self.eye = np.asarray(spec.position_m, dtype=np.float64)
        self._eye_xyz = tuple(float(c) for c in self.eye)  # Python floats keep float32 maths float32
        self.r_valid = _valid_radius(self.dist)
        light = np.asarray(world.lighting.light_direction, dtype=np.float64)
        self.light = light / np.linalg.norm(light)
        self.shadow_shift = -self.light[:2] / self.light[2] if self.light[2] < -1e-6 else None
        cam_key = zlib.crc32(spec.id.encode())
        self._seed = (int(world.seed) & 0xFFFFFFFF, cam_key, int(seed) & 0xFFFFFFFF)
        self._drift_phase = float(
            np.random.default_rng([int(world.seed) & 0xFFFFFFFF, 7]).uniform(0, 2 * np.pi)
        )
        self._person_index = {p.name: k for k, p in enumerate(world.people)}
        # Nearest planes first: a face cannot be hit by rays already stopped closer than its plane.
        self._faces = sorted(_static_faces(world), key=lambda f: abs(float(f.normal @ (self.eye - f.p0))))
        self._vignette = self._vignette_map()
        key = (
            world.model_dump_json(exclude={"people", "robots", "http_port"}),
            spec.model_dump_json(exclude={"noise_sigma", "jpeg_quality", "fps"}),
            max(1, int(supersample)),
        )
        cached = _STATIC_CACHE.get(key)
        if cached is None:
            self._build_floor_maps()
            self._cast_static(key[2])
            cached = {name: getattr(self, name) for name in _STATIC_FIELDS}
            for arr in cached.values():
                arr.flags.writeable = False
            _STATIC_CACHE[key] = cached
            while len(_STATIC_CACHE) > STATIC_CACHE_SIZE:
                _STATIC_CACHE.popitem(last=False)
        else:
            _STATIC_CACHE.move_to_end(key)
            self.__dict__.update(cached)
        self._build_noise_bank()

    def _vignette_map(self) -> np.ndarray:
        """Relative brightness of each pixel: 1 at the principal point, 1 − vignetting at the corners."""
        cx, cy = self.K[0, 2], self.K[1, 2]
        corner2 = max(
            (cx - x) ** 2 + (cy - y) ** 2 for x in (0, self.width - 1) for y in (0, self.height - 1)
        )
        u, v = np.meshgrid(np.arange(self.width, dtype=np.float32), np.arange(self.height, dtype=np.float32))
        return (1.0 - self.spec.vignetting * ((u - cx) ** 2 + (v - cy) ** 2) / corner2).astype(np.float32)

    @property
    def rays(self) -> np.ndarray:
        """Unit world-frame viewing ray of every pixel, (H, W, 3)."""
        return np.stack([self._rx, self._ry, self._rz], axis=-1)

    @property
    def floor_xyz(self) -> np.ndarray:
        """The floor point (m) each pixel sees, (H, W, 3); NaN where it sees no floor."""
        return np.stack([self._fx, self._fy, self._fz], axis=-1)

    # ----- geometry --------------------------------------------------------------------------------------

    def _undistort(self, u: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Undistorted normalized coordinates of pixels: a coarse cv2.undistortPoints grid, interpolated,
        then refined by fixed-point iterations of the exact model (converges in a few steps from there)."""
        step = 8.0
        gu = np.arange(u.min() - step, u.max() + 2 * step, step)
        gv = np.arange(v.min() - step, v.max() + 2 * step, step)
        cu, cv_ = np.meshgrid(gu, gv)
        pts = np.stack([cu.ravel(), cv_.ravel()], axis=-1).reshape(-1, 1, 2)
        crit = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 100, 1e-9)
        coarse = (
            cv2.undistortPoints(pts, self.K, self.dist, criteria=crit)
            .reshape(*cu.shape, 2)
            .astype(np.float32)
        )
        mu = ((u - gu[0]) / step).astype(np.float32)
        mv = ((v - gv[0]) / step).astype(np.float32)
        guess = _sample(coarse, mu, mv, cv2.BORDER_REPLICATE).astype(np.float64)
        xd = (u - self.K[0, 2]) / self.K[0, 0]
        yd = (v - self.K[1, 2]) / self.K[1, 1]
        k1, k2, p1, p2, k3 = self.dist
        x, y = guess[..., 0], guess[..., 1]
        for _ in range(6):
            r2 = x * x + y * y
            radial = 1 + r2 * (k1 + r2 * (k2 + r2 * k3))
            x = (xd - (2 * p1 * x * y + p2 * (r2 + 2 * x * x))) / radial
            y = (yd - (p1 * (r2 + 2 * y * y) + 2 * p2 * x * y)) / radial
        return x, y

    def _rays(self, u: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Unit world-frame rays of pixel coordinates (arrays of one shape) and their validity."""
        xn, yn = self._undistort(u, v)
        xd, yd = _distort(xn, yn, self.dist)
        res_px = np.hypot(xd * self.K[0, 0] + self.K[0, 2] - u, yd * self.K[1, 1] + self.K[1, 2] - v)
        valid = (res_px < 0.01) & (np.hypot(xn, yn) < self.r_valid) & np.isfinite(xn)
        d = np.empty((*u.shape, 3))
        r = self.R  # world ray = R^T @ (xn, yn, 1)
        for k in range(3):
            d[..., k] = r[0, k] * xn + r[1, k] * yn + r[2, k]
        d[~valid] = r[2]
        d /= np.sqrt((d * d).sum(axis=-1))[..., None]
        return d, valid

    def project(self, points_m: np.ndarray) -> np.ndarray:
        """Pixels (N, 2) of world points (N, 3) through the full camera model; NaN if not in the image."""
        pts = np.asarray(points_m, dtype=np.float64).reshape(-1, 3)
        if len(pts) == 0:
            return np.zeros((0, 2))
        p_cam = pts @ self.R.T + self.t
        uv = cv2.projectPoints(pts, self.rvec, self.t, self.K, self.dist)[0].reshape(-1, 2)
        with np.errstate(invalid="ignore", divide="ignore"):
            rn = np.hypot(p_cam[:, 0], p_cam[:, 1]) / p_cam[:, 2]
        ok = (p_cam[:, 2] > 1e-6) & (rn < self.r_valid)
        ok &= (
            (uv[:, 0] >= -0.5)
            & (uv[:, 0] < self.width - 0.5)
            & (uv[:, 1] >= -0.5)
            & (uv[:, 1] < self.height - 0.5)
        )
        uv[~ok] = np.nan
        return uv

    def ground_to_pixel(self, xy: np.ndarray) -> np.ndarray:
        """The true pixel (N, 2) of ground points (N, 2) m, on the floor incl. bumps; NaN if behind/outside."""
        xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
        z = self.world.floor_height_m(xy[:, 0], xy[:, 1])
        return self.project(np.column_stack([xy, z]))

    def ground_visible(self, xy: np.ndarray) -> np.ndarray:
        """Whether ground points (N, 2) are in the image and not hidden by walls or solids (bool, N)."""
        xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
        uv = self.ground_to_pixel(xy)
        ok = np.isfinite(uv[:, 0])
        out = np.zeros(len(xy), dtype=bool)
        if not ok.any():
            return out
        z = self.world.floor_height_m(xy[ok, 0], xy[ok, 1])
        rng_m = np.linalg.norm(np.column_stack([xy[ok], z]) - self.eye, axis=1)
        iu = np.clip(np.rint(uv[ok, 0]).astype(int), 0, self.width - 1)
        iv = np.clip(np.rint(uv[ok, 1]).astype(int), 0, self.height - 1)
        out[ok] = self.depth_m[iv, iu] >= rng_m * 0.98 - 0.02
        return out

    def _pixel_bbox(self, pts: np.ndarray, pad: int = 2) -> tuple[int, int, int, int] | None:
        """Pixel bounding box (v0, v1, u0, u1) of the image of an object whose silhouette edges are `pts`."""
        p_cam = pts @ self.R.T + self.t
        z = p_cam[:, 2]
        if np.any(z < 1e-3) or np.any(np.hypot(p_cam[:, 0], p_cam[:, 1]) / z > self.r_valid):
            return (0, self.height, 0, self.width) if np.any(z > 0) else None
        uv = cv2.projectPoints(pts, self.rvec, self.t, self.K, self.dist)[0].reshape(-1, 2)
        u0 = max(int(math.floor(uv[:, 0].min())) - pad, 0)
        u1 = min(int(math.ceil(uv[:, 0].max())) + pad + 1, self.width)
        v0 = max(int(math.floor(uv[:, 1].min())) - pad, 0)
        v1 = min(int(math.ceil(uv[:, 1].max())) + pad + 1, self.height)
        if u0 >= u1 or v0 >= v1:
            return None
        return v0, v1, u0, u1

    # ----- static scene ----------------------------------------------------------------------------------

    def _shade(self, normal: np.ndarray) -> np.ndarray:
        """Brightness factor of surfaces with unit normals (..., 3) facing the camera side."""
        lit = np.clip(-(normal @ self.light), 0.0, 1.0)
        return SHADE_MIN + (1 - SHADE_MIN) * lit

    def _build_floor_maps(self) -> None:
        """The floor texture and the static shadow map, both top-down rasters."""
        floor = self.world.floor
        outline = np.asarray(self.world.outline, float)
        lo = outline.min(axis=0) - 1.0
        hi = outline.max(axis=0) + 1.0
        cell = max(floor.texture_scale_m, float((hi - lo).max()) / 3000)
        n = np.ceil((hi - lo) / cell).astype(int) + 1
        rng = np.random.default_rng([floor.texture_seed & 0xFFFFFFFF, 1])
        fine = rng.uniform(-1, 1, (n[1], n[0]))
        tex = 0.6 * fine
        for octave, amp in ((4, 0.35), (16, 0.45)):
            m = np.ceil(n / octave).astype(int) + 1
            coarse = rng.uniform(-1, 1, (m[1], m[0]))
            tex += (
                amp
                * cv2.resize(coarse, (m[0] * octave, m[1] * octave), interpolation=cv2.INTER_LINEAR)[
                    : n[1], : n[0]
                ]
            )
        self._tex = tex.astype(np.float32)
        self._tex_origin, self._tex_cell = lo, cell
        # Static shadows: 2 cm raster, softened to a few cm of penumbra.
        self._sh_cell = 0.02
        ns = np.ceil((hi - lo) / self._sh_cell).astype(int) + 1
        shadow = np.zeros((ns[1], ns[0]), np.float32)
        if self.shadow_shift is not None and self.world.lighting.shadow_strength > 0:
            for poly in _shadow_footprints(self.world, self.shadow_shift):
                px = np.rint((poly - lo) / self._sh_cell * 16).astype(np.int32)
                cv2.fillPoly(shadow, [px], 1.0, lineType=cv2.LINE_8, shift=4)
            shadow = cv2.GaussianBlur(shadow, (5, 5), 1.2)
        self._shadow_map = shadow

    def _floor_colour(self, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Lit and fully shadowed colour (..., 3) of floor points p (..., 3)."""
        floor = self.world.floor
        x, y = p[..., 0], p[..., 1]
        mx = ((x - self._tex_origin[0]) / self._tex_cell - 0.5).astype(np.float32)
        my = ((y - self._tex_origin[1]) / self._tex_cell - 0.5).astype(np.float32)
        tex = _sample(self._tex, mx, my, cv2.BORDER_REFLECT)
        col = np.asarray(floor.base_color_bgr, np.float32) + np.float32(floor.contrast) * tex[..., None]
        if floor.tile_m > 0:
            gx = np.abs(x / floor.tile_m - np.rint(x / floor.tile_m)) * floor.tile_m
            gy = np.abs(y / floor.tile_m - np.rint(y / floor.tile_m)) * floor.tile_m
            col[np.minimum(gx, gy) < TILE_LINE_M / 2] *= 0.6
        for m in floor.markers:
            col[(x - m.x_m) ** 2 + (y - m.y_m) ** 2 <= m.radius_m**2] = m.color_bgr
        if floor.bumps:
            normal = np.zeros(p.shape, np.float32)
            normal[..., 2] = 1.0
            for b in floor.bumps:
                g = (
                    b.height_m
                    * np.exp(-((x - b.x_m) ** 2 + (y - b.y_m) ** 2) / (2 * b.sigma_m**2))
                    / b.sigma_m**2
                )
                normal[..., 0] += g * (x - b.x_m)
                normal[..., 1] += g * (y - b.y_m)
            normal /= np.sqrt((normal * normal).sum(axis=-1))[..., None]
            col *= self._shade(normal)[..., None]
        else:
            col *= np.float32(self._shade(np.array([0.0, 0.0, 1.0])))
        sx = ((x - self._tex_origin[0]) / self._sh_cell).astype(np.float32)
        sy = ((y - self._tex_origin[1]) / self._sh_cell).astype(np.float32)
        sh = _sample(self._shadow_map, sx, sy, cv2.BORDER_CONSTANT)
        strength = self.world.lighting.shadow_strength
        dark = col * np.float32(1 - strength)
        return col * (1 - np.float32(strength) * sh[..., None]), dark

    def _floor_hit(self, d: np.ndarray) -> np.ndarray:
        """Distance along rays to the floor (bumps included); inf if the ray does not go down."""
        cz = self.eye[2]
        with np.errstate(divide="ignore", invalid="ignore"):
            t = np.where(d[..., 2] < -1e-9, -cz / d[..., 2], np.inf)
        if self.world.floor.bumps:
            down = np.isfinite(t)
            tt, dd = t[down], d[down]
            for _ in range(12):  # fixed point of z_ray(t) = h(x(t), y(t))
                h = self.world.floor_height_m(self.eye[0] + tt * dd[:, 0], self.eye[1] + tt * dd[:, 1])
                t_new = (h - cz) / dd[:, 2]
                converged = np.max(np.abs(t_new - tt)) < 1e-6
                tt = t_new
                if converged:
                    break
            t[down] = tt
            t = np.where(t > 0, t, np.inf)
        return t

    def _cast(self, u: np.ndarray, v: np.ndarray) -> dict[str, np.ndarray]:
        """Cast the rays of pixel coordinates u, v (flat arrays) against the static scene."""
        d, valid = self._rays(u, v)
        t_best = self._floor_hit(d)
        t_best[~valid] = np.inf
        is_floor = np.isfinite(t_best)
        p_floor = self.eye + np.where(is_floor[..., None], t_best[..., None], 0.0) * d
        is_floor &= _in_polygon(p_floor[..., 0], p_floor[..., 1], np.asarray(self.world.outline, float))
        t_best[~is_floor] = np.inf  # no floor beyond the outline (seen over a wall top): the dim outside
        lit, dark = self._floor_colour(p_floor)
        lit[~is_floor] = CEILING_BGR
        dark[~is_floor] = CEILING_BGR
        rows = np.rint(v)  # non-decreasing for every caller: the pixel grid and the edge samples
        for face in self._faces:
            if face.outward is not None and float(face.outward @ (self.eye - face.p0)) <= 0:
                continue  # a back face of a closed solid: its front faces are hit first
            corners = face.corners()
            edges = np.concatenate(
                [np.linspace(a, b, 9) for a, b in zip(corners, np.roll(corners, -1, 0), strict=True)]
            )
            box = self._pixel_bbox(edges, pad=2)
            if box is None:
                continue
            i0, i1 = np.searchsorted(rows, [box[0] - 1, box[1]], side="left")
            plane_m = abs(float(face.normal @ (self.eye - face.p0)))
            uu = u[i0:i1]
            keep = (uu >= box[2] - 1) & (uu < box[3]) & valid[i0:i1] & (t_best[i0:i1] > plane_m)
            sel = i0 + np.flatnonzero(keep)
            if len(sel) == 0:
                continue
            proj = d[sel] @ np.stack([face.normal, face.e1, face.e2], axis=1)
            rel = self.eye - face.p0
            with np.errstate(divide="ignore", invalid="ignore"):
                t = -(rel @ face.normal) / proj[:, 0]
            s = rel @ face.e1 + t * proj[:, 1]
            w = rel @ face.e2 + t * proj[:, 2]
            if face.size is not None:
                inside = (s >= 0) & (s <= face.size[0]) & (w >= 0) & (w <= face.size[1])
            else:
                inside = _in_polygon(s, w, face.poly)
            hit = inside & (t > 1e-6) & (t < t_best[sel])
            if not hit.any():
                continue
            n = face.normal if float(face.normal @ (self.eye - face.p0)) >= 0 else -face.normal
            cols = np.broadcast_to(face.color * self._shade(n), (int(hit.sum()), 3)).copy()
            if face.skirting:
                cols[w[hit] < SKIRTING_M] *= 0.55
            idx = sel[hit]
            t_best[idx] = t[hit]
            is_floor[idx] = False
            lit[idx] = cols
            dark[idx] = cols
        lit[~valid] = 0
        dark[~valid] = 0
        t_best[~valid] = 0.0  # outside the lens' field: nothing may be drawn there
        return {"t": t_best, "floor": is_floor, "lit": lit, "dark": dark, "d": d, "valid": valid}

    def _cast_static(self, ss: int) -> None:
        """The static image, depth, floor points and rays of every pixel; edges antialiased with ss² rays."""
        w, h = self.width, self.height
        uu, vv = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
        centre = self._cast(uu.ravel(), vv.ravel())
        self.depth_m = centre["t"].reshape(h, w).astype(np.float32)
        self.floor_mask = centre["floor"].reshape(h, w)
        rays = centre["d"].reshape(h, w, 3).astype(np.float32)
        self._rx, self._ry, self._rz = (np.ascontiguousarray(rays[..., k]) for k in range(3))
        self.valid_mask = centre["valid"].reshape(h, w)
        t_floor = np.where(centre["floor"], centre["t"], 0.0)[:, None]
        xyz = np.where(centre["floor"][:, None], self.eye + centre["d"] * t_floor, np.nan)
        xyz = xyz.reshape(h, w, 3).astype(np.float32)
        self._fx, self._fy, self._fz = (np.ascontiguousarray(xyz[..., k]) for k in range(3))
        lit = centre["lit"].reshape(h, w, 3)
        dark = centre["dark"].reshape(h, w, 3)
        if ss > 1:
            # Supersample only where the centre image changes (edges, lines, marks): flat areas need no AA.
            img = np.clip(lit, 0, 255).astype(np.uint8)
            k = np.ones((3, 3), np.uint8)
            spread = (cv2.dilate(img, k).astype(np.int16) - cv2.erode(img, k)).max(axis=-1)
            edge = np.nonzero((spread > 5).ravel() & centre["valid"])[0]
            if len(edge):
                offs = (np.arange(ss) + 0.5) / ss - 0.5
                du, dv = (a.ravel() for a in np.meshgrid(offs, offs))
                su = (uu.ravel()[edge][:, None] + du[None, :]).ravel()
                sv = (vv.ravel()[edge][:, None] + dv[None, :]).ravel()
                sup = self._cast(su, sv)
                lit.reshape(-1, 3)[edge] = sup["lit"].reshape(len(edge), ss * ss, 3).mean(axis=1)
                dark.reshape(-1, 3)[edge] = sup["dark"].reshape(len(edge), ss * ss, 3).mean(axis=1)
        self.static_bgr = np.clip(np.rint(lit * self._vignette[..., None]), 0, 255).astype(np.uint8)
        self._static_dark = np.clip(np.rint(dark * self._vignette[..., None]), 0, 255).astype(np.uint8)
        sigma = self.spec.blur_sigma_px
        k = 2 * math.ceil(2 * sigma) + 1
        self._static_blurred = (
            cv2.GaussianBlur(self.static_bgr, (k, k), sigma) if sigma > 0 else self.static_bgr
        )

    def _build_noise_bank(self) -> None:
        sigma = self.spec.noise_sigma
        rng = np.random.default_rng([*self._seed, 3])
        shape = (NOISE_BANK, self.height + NOISE_PAD_PX, self.width + NOISE_PAD_PX, 3)
        noise = (
            np.rint(rng.standard_normal(shape, dtype=np.float32) * sigma) if sigma > 0 else np.zeros(shape)
        )
        # Stored offset by NOISE_OFFSET so one cv2.addWeighted applies gain and noise: img·g + (n + 64) − 64.
        self._noise = np.clip(noise + NOISE_OFFSET, 0, 255).astype(np.uint8)

    # ----- per frame -------------------------------------------------------------------------------------

    def gain(self, t_s: float, rng: np.random.Generator | None) -> float:
        """The global brightness factor at `t_s`: ambient · slow drift · flicker (random part only with rng)."""
        light = self.world.lighting
        g = light.ambient * (
            1 + light.drift_amplitude * math.sin(2 * math.pi * t_s / light.drift_period_s + self._drift_phase)
        )
        if light.flicker_amplitude > 0:
            if light.flicker_hz > 0:
                g *= 1 + light.flicker_amplitude * math.sin(2 * math.pi * light.flicker_hz * t_s)
            elif rng is not None:
                g *= 1 + light.flicker_amplitude * float(np.clip(rng.standard_normal(), -3, 3))
        return g

    def _robot_box(self, body: RobotBody) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Base centre (on the floor under the robot) and local bounds of the robot's body box."""
        m = body.model
        z0 = float(self.world.floor_height_m(np.array(body.x_m), np.array(body.y_m)))
        centre = np.array([body.x_m, body.y_m, z0])
        lo = np.array([-m.length_rear_m, -m.width_m / 2, 0.0], np.float32)
        hi = np.array([m.length_front_m, m.width_m / 2, m.height_m], np.float32)
        return centre, lo, hi

    def _person_shape(self, k: int, xy: tuple[float, float]) -> tuple[float, float, np.ndarray, float]:
        """Floor height, shoulder height, head centre and head radius of person k standing at xy."""
        person = self.world.people[k]
        z0 = float(self.world.floor_height_m(np.array(xy[0]), np.array(xy[1])))
        rh = HEAD_RADIUS_M * person.height_m / 1.75
        head = np.array([xy[0], xy[1], z0 + person.height_m - rh])
        return z0, z0 + person.height_m - 2 * rh, head, rh

    def _crop_rays(self, box):
        v0, v1, u0, u1 = box
        return self._rx[v0:v1, u0:u1], self._ry[v0:v1, u0:u1], self._rz[v0:v1, u0:u1]

    def _robot_colours(self, body: RobotBody) -> np.ndarray:
        """Colours (7, 3) of the box faces -x +x -y +y -z +z (top plate) and the top's dark front third."""
        c, s = math.cos(body.theta_rad), math.sin(body.theta_rad)
        normals = np.array([[-c, -s, 0], [c, s, 0], [s, -c, 0], [-s, c, 0], [0, 0, -1], [0, 0, 1], [0, 0, 1]])
        base = np.asarray(body.color_bgr, float)
        cols = np.tile(base, (7, 1))
        cols[5] = 0.55 * base + 0.45 * 255  # a light top plate ...
        cols[6] = 40.0  # ... whose dark front third shows the heading
        return np.clip(np.rint(cols * self._shade(normals)[:, None]), 0, 255).astype(np.uint8)

    def _draw_robot(self, body: RobotBody, label: int, frame: _Frame) -> None:
        centre, lo, hi = self._robot_box(body)
        box = self._pixel_bbox(_edge_samples(_box_corners(centre, body.theta_rad, lo, hi)))
        if box is None:
            return
        o, d = bodies.box_frame(*self._eye_xyz, *self._crop_rays(box), centre, body.theta_rad)
        t_near, t_far, near_x, near_y = bodies.slab(o, d, lo, hi)
        vis = (t_far >= t_near) & (t_near > bodies.EPS_M) & (t_near < frame.depth_crop(box))
        idx = np.flatnonzero(vis)
        if len(idx) == 0:
            return
        t = t_near.ravel()[idx]
        axis = np.full(len(idx), 2, np.intp)
        axis[near_y.ravel()[idx] == t] = 1
        axis[near_x.ravel()[idx] == t] = 0
        d_axis = np.choose(axis, [d[0].ravel()[idx], d[1].ravel()[idx], d[2].ravel()[idx]])
        face = 2 * axis + (d_axis < 0)  # entering against an axis = through its + face
        x_entry = o[0] + t * d[0].ravel()[idx]
        face[(face == 5) & (x_entry > hi[0] - 0.35 * (hi[0] - lo[0]))] = 6
        frame.paint(box, idx, t, self._robot_colours(body)[face], label)

    def _draw_person(self, k: int, xy: tuple[float, float], frame: _Frame) -> None:
        person = self.world.people[k]
        x, y = float(xy[0]), float(xy[1])
        z0, z_shoulder, head, rh = self._person_shape(k, xy)
        r = person.radius_m
        lo, hi = np.array([-r, -r, 0]), np.array([r, r, person.height_m])
        box = self._pixel_bbox(_edge_samples(_box_corners(np.array([x, y, z0]), 0.0, lo, hi)))
        if box is None:
            return
        dx, dy, dz = self._crop_rays(box)
        t_side, t_cap = bodies.cylinder(*self._eye_xyz, dx, dy, dz, x, y, z0, z_shoulder, r)
        t_head = bodies.sphere(*self._eye_xyz, dx, dy, dz, head, rh)
        t_all = np.fmin(np.fmin(t_side, t_cap), t_head)
        idx = np.flatnonzero(t_all < frame.depth_crop(box))
        if len(idx) == 0:
            return
        t = t_all.ravel()[idx]
        ex, ey, ez = self._eye_xyz
        px = ex + t * dx.ravel()[idx]
        py = ey + t * dy.ravel()[idx]
        pz = ez + t * dz.ravel()[idx]
        on_head = t_head.ravel()[idx] == t
        on_side = (t_side.ravel()[idx] == t) & ~on_head
        lx, ly, lz = (float(c) for c in self.light)
        # Lambert term -n·l: shoulders face up, the side's normal is radial, the head's spherical.
        lambert = np.full(len(idx), -lz, np.float32)
        lambert[on_side] = -(lx * (px[on_side] - x) + ly * (py[on_side] - y)) / r
        hx, hy, hz = (float(c) for c in head)
        lambert[on_head] = -(lx * (px[on_head] - hx) + ly * (py[on_head] - hy) + lz * (pz[on_head] - hz)) / rh
        shade = SHADE_MIN + (1 - SHADE_MIN) * np.clip(lambert, 0.0, 1.0)
        region = np.zeros(len(idx), np.intp)  # shirt, trousers, head
        region[on_side & (pz < z0 + 0.47 * person.height_m)] = 1
        region[on_head] = 2
        palette = np.array([person.color_bgr, (70, 50, 40), (110, 140, 190)], np.float32)
        col = palette[region] * shade[:, None]
        frame.paint(box, idx, t, col, 100 + k)

    def _shadow_region(self, pts_world: np.ndarray, z_floor: float):
        """Pixel box of the floor an object bounded by `pts_world` may shadow, and its floor points."""
        ground = pts_world.copy()
        ground[:, :2] += (pts_world[:, 2:3] - z_floor) * self.shadow_shift
        ground[:, 2] = z_floor
        box = self._pixel_bbox(ground, pad=3)
        if box is None:
            return None
        v0, v1, u0, u1 = box
        return box, (self._fx[v0:v1, u0:u1], self._fy[v0:v1, u0:u1], self._fz[v0:v1, u0:u1])

    def _cast_shadows(self, robots: Sequence[RobotBody], people, frame: _Frame) -> None:
        """Darken the floor where a robot or person blocks the light (exact shadow rays from floor points).

        Floor points are NaN off the floor, so those pixels never test as shadowed."""
        to_light = tuple(float(-c) for c in self.light)
        for body in robots:
            centre, lo, hi = self._robot_box(body)
            found = self._shadow_region(
                _edge_samples(_box_corners(centre, body.theta_rad, lo, hi)), centre[2]
            )
            if found is not None:
                box, floor = found
                o, d = bodies.box_frame(*floor, *to_light, centre, body.theta_rad)
                t_near, t_far, _, _ = bodies.slab(o, d, lo, hi)
                frame.shade(box, (t_far >= t_near) & (t_far > 1e-4))
        for name, xy in people.items():
            k = self._person_index.get(name)
            if xy is None or k is None:
                continue
            person = self.world.people[k]
            x, y = float(xy[0]), float(xy[1])
            z0, z_shoulder, head, rh = self._person_shape(k, xy)
            r = person.radius_m
            corners = _box_corners(
                np.array([x, y, z0]), 0.0, np.array([-r, -r, 0]), np.array([r, r, person.height_m])
            )
            found = self._shadow_region(_edge_samples(corners), z0)
            if found is not None:
                box, floor = found
                t_side, t_cap = bodies.cylinder(*floor, *to_light, x, y, z0, z_shoulder, r)
                t_head = bodies.sphere(*floor, *to_light, head, rh)
                frame.shade(box, np.isfinite(np.fmin(np.fmin(t_side, t_cap), t_head)))

    def render(
        self,
        t_s: float,
        robots: Sequence[RobotBody],
        people: Mapping[str, tuple[float, float] | None],
        *,
        noise: bool = True,
    ) -> Render:
        """The camera's frame at sim time `t_s` with these robots and people (name -> (x_m, y_m) or None).

        With `noise=False` the frame is deterministic and clean: no sensor noise and no random flicker
        (drift and sinusoidal flicker, being functions of t, stay). Noisy frames are a pure function of the
        arguments too (the randomness is seeded from the world, the camera, `seed` and t_s).
        """
        if not math.isfinite(t_s):
            raise ValueError(f"camera {self.spec.id}: render time must be finite, got {t_s!r}")
        frame = _Frame(self)
        robots = list(robots)[:99]
        robots = [b if np.isfinite([b.x_m, b.y_m, b.theta_rad]).all() else None for b in robots]
        people = {
            n: xy
            for n, xy in people.items()
            if xy is not None and np.isfinite(xy).all() and n in self._person_index
        }
        for i, body in enumerate(robots):
            if body is not None:
                self._draw_robot(body, i + 1, frame)
        robots = [b for b in robots if b is not None]
        for name, xy in people.items():
            if self._person_index[name] < 156:
                self._draw_person(self._person_index[name], xy, frame)
        if self.shadow_shift is not None and self.world.lighting.shadow_strength > 0:
            self._cast_shadows(robots, people, frame)
        sigma = self.spec.blur_sigma_px
        img = frame.blurred(self._static_blurred, sigma) if sigma > 0 else frame.img
        rng = np.random.default_rng([*self._seed, int(round(t_s * 1e6)) % (1 << 62)]) if noise else None
        g = self.gain(t_s, rng)
        if rng is not None and self.spec.noise_sigma > 0:
            k = int(rng.integers(NOISE_BANK))
            dy, dx = (int(x) for x in rng.integers(0, NOISE_PAD_PX, 2))
            bank = self._noise[k, dy : dy + self.height, dx : dx + self.width]
            img = cv2.addWeighted(img, g, bank, 1.0, -float(NOISE_OFFSET))
        elif abs(g - 1.0) > 1e-6:
            img = cv2.convertScaleAbs(img, alpha=g)
        return Render(image_bgr=img, labels=frame.labels, shadow_mask=frame.shadow, t_s=t_s, gain=g)

    def encode_jpeg(self, image: np.ndarray) -> bytes:
        """JPEG bytes of an image at the camera's `jpeg_quality`."""
        ok, buf = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, int(self.spec.jpeg_quality)])
        if not ok:
            raise RuntimeError(f"camera {self.spec.id}: JPEG encoding failed")
        return buf.tobytes()


class _Frame:
    """The buffers of one frame being drawn: image, z-buffer, labels, shadow mask."""

    def __init__(self, cam: CameraRenderer) -> None:
        self.img = cam.static_bgr.copy()
        self.depth = cam.depth_m.copy()
        self.labels = np.zeros(cam.depth_m.shape, np.uint8)
        self.shadow = np.zeros(cam.depth_m.shape, bool)
        self._dark = cam._static_dark
        self._vignette = cam._vignette
        self.dirty: list[tuple[int, int, int, int]] = []  # pixel boxes changed from the static image

    def depth_crop(self, box) -> np.ndarray:
        """The z-buffer (m along the ray) inside a pixel box."""
        v0, v1, u0, u1 = box
        return self.depth[v0:v1, u0:u1]

    def paint(self, box, idx: np.ndarray, t: np.ndarray, col: np.ndarray, label: int) -> None:
        """Write pixels of a box (flat indices `idx` into it): colours (M, 3) 0-255, distances, a label."""
        v0, _, u0, u1 = box
        flat = (idx // (u1 - u0) + v0) * self.img.shape[1] + (idx % (u1 - u0) + u0)
        self.img.reshape(-1, 3)[flat] = (col * self._vignette.reshape(-1)[flat, None] + 0.5).astype(np.uint8)
        self.depth.reshape(-1)[flat] = t
        self.labels.reshape(-1)[flat] = label
        self.dirty.append(box)

    def shade(self, box, shadowed: np.ndarray) -> None:
        """Put the `shadowed` floor pixels of a box in shadow, except where a body is drawn (no stacking)."""
        v0, v1, u0, u1 = box
        mask = shadowed & (self.labels[v0:v1, u0:u1] == 0)
        self.shadow[v0:v1, u0:u1] |= mask
        np.copyto(self.img[v0:v1, u0:u1], self._dark[v0:v1, u0:u1], where=mask[..., None])
        self.dirty.append(box)

    def blurred(self, static_blurred: np.ndarray, sigma_px: float) -> np.ndarray:
        """The frame as through the lens' blur: the pre-blurred static image, re-blurred only around the
        changed boxes (with enough context that the result equals blurring the whole frame)."""
        k = 2 * math.ceil(2 * sigma_px) + 1
        r = k // 2
        out = static_blurred.copy()
        h, w = out.shape[:2]
        for v0, v1, u0, u1 in self.dirty:
            iv0, iv1, iu0, iu1 = max(v0 - r, 0), min(v1 + r, h), max(u0 - r, 0), min(u1 + r, w)
            cv0, cv1, cu0, cu1 = max(iv0 - r, 0), min(iv1 + r, h), max(iu0 - r, 0), min(iu1 + r, w)
            patch = cv2.GaussianBlur(self.img[cv0:cv1, cu0:cu1], (k, k), sigma_px)
            out[iv0:iv1, iu0:iu1] = patch[iv0 - cv0 : iv1 - cv0, iu0 - cu0 : iu1 - cu0]
        return out


_CORNER_BITS = np.array([[i >> 2 & 1, i >> 1 & 1, i & 1] for i in range(8)], dtype=np.float64)


def _box_corners(centre: np.ndarray, yaw: float, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """The 8 corners (world) of a yawed box [lo, hi] (local frame) at `centre`."""
    c, s = math.cos(yaw), math.sin(yaw)
    local = np.asarray(lo, np.float64) + _CORNER_BITS * (
        np.asarray(hi, np.float64) - np.asarray(lo, np.float64)
    )
    rot = np.array([[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]])
    return np.asarray(centre, np.float64) + local @ rot


_BOX_EDGES = [(0, 1), (2, 3), (4, 5), (6, 7), (0, 2), (1, 3), (4, 6), (5, 7), (0, 4), (1, 5), (2, 6), (3, 7)]


def _edge_samples(corners: np.ndarray, n: int = 5) -> np.ndarray:
    """Points along the 12 edges of a box given by `_box_corners` (so a bounding box survives distortion)."""
    f = np.linspace(0.0, 1.0, n)[None, :, None]
    a = corners[[e[0] for e in _BOX_EDGES]][:, None, :]
    b = corners[[e[1] for e in _BOX_EDGES]][:, None, :]
    return (a + f * (b - a)).reshape(-1, 3)


# ---------------------------------------------------------------------------------------------------------
# Benchmark


def bench_render(world: World, cam_index: int = 0, frames: int = 90) -> dict[str, float]:
    """Time `render` (and JPEG encoding) of one camera of `world` with its robots moving near their start
    poses and its people walking (those off stage are put at their path's mean point).

    Returns render_ms_median, render_ms_p90 (wall clock), render_cpu_ms_median (this thread's CPU time:
    what the frame costs when other processes compete for the cores), encode_ms_median, precompute_s,
    width, height.
    """
    from sim.people import people_positions

    spec = world.cameras[cam_index]
    t0 = time.perf_counter()
    renderer = CameraRenderer(world, spec)
    precompute_s = time.perf_counter() - t0
    models = [robot_model(r.model) for r in world.robots]
    render_ms, render_cpu_ms, encode_ms = [], [], []
    for i in range(frames):
        t_s = i / spec.fps
        bodies = [
            RobotBody(
                r.id, m, r.start[0] + 0.3 * math.sin(t_s / 3), r.start[1], r.start[2] + t_s / 5, r.color_bgr
            )
            for r, m in zip(world.robots, models, strict=True)
        ]
        people = people_positions(world, t_s)
        for p in world.people:  # keep everyone on stage: a walking person is part of the load measured
            if people[p.name] is None:
                people[p.name] = tuple(np.mean(p.path, axis=0))
        a, a_cpu = time.perf_counter(), time.thread_time()
        frame = renderer.render(t_s, bodies, people)
        b, b_cpu = time.perf_counter(), time.thread_time()
        renderer.encode_jpeg(frame.image_bgr)
        c = time.perf_counter()
        render_ms.append((b - a) * 1e3)
        render_cpu_ms.append((b_cpu - a_cpu) * 1e3)
        encode_ms.append((c - b) * 1e3)
    return {
        "render_ms_median": float(np.median(render_ms)),
        "render_ms_p90": float(np.percentile(render_ms, 90)),
        "render_cpu_ms_median": float(np.median(render_cpu_ms)),
        "encode_ms_median": float(np.median(encode_ms)),
        "precompute_s": precompute_s,
        "width": spec.width,
        "height": spec.height,
    }


def example_world() -> World:
    """A small self-contained arena (6 × 5 m, one corner camera, a robot, a person) for benchmarks and tests."""
    return World.model_validate(
        {
            "name": "camera-example",
            "prior_map": "none.map.yaml",
            "seed": 3,
            "outline": [(0, 0), (6, 0), (6, 5), (0, 5)],
            "walls": [{"points": [(4.2, 5.0), (4.2, 3.8)], "height_m": 2.0}],
            "solids": [
                {"polygon": [(2.0, 3.0), (2.8, 3.0), (2.8, 3.6), (2.0, 3.6)], "height_m": 0.75},
                {"polygon": [(5.2, 0.8), (5.8, 0.8), (5.8, 1.6)], "height_m": 1.2, "color_bgr": (60, 90, 60)},
            ],
            "floor": {
                "texture_seed": 5,
                "tile_m": 0.5,
                "bumps": [{"x_m": 3.5, "y_m": 1.5, "height_m": 0.04, "sigma_m": 0.4}],
                "markers": [{"x_m": 1.5, "y_m": 1.0}, {"x_m": 3.5, "y_m": 1.5}, {"x_m": 4.5, "y_m": 3.0}],
            },
            "people": [{"name": "walker", "path": [(1.0, 4.2), (5.0, 2.2)], "start_s": 0.0, "pause_s": 3.0}],
            "robots": [{"id": "r1", "start": (2.5, 1.8, 0.5)}],
            "cameras": [
                {
                    "id": "cam0",
                    "position_m": (0.15, 0.15, 2.6),
                    "look_at_m": (3.6, 3.0, 0.0),
                    "fx": 480.0,
                    "fy": 480.0,
                    "distortion": (-0.22, 0.06, 0.0008, -0.0005, -0.005),
                    "noise_sigma": 2.0,
                }
            ],
        }
    )
