"""What a fixed camera of the simulated site sees: the static scene plus the moving bodies, per frame.

The static scene (`sim.camera_scene`: floor, walls, solids, their shadows, cast once per camera through the
lens model of `sim.camera_lens`) gives every pixel's ray, depth and floor point. Per frame only the moving
bodies are intersected with the rays of their on-image bounding box (`sim.camera_bodies`: a robot is a box,
a person a cylinder plus a head), depth-tested against the static scene and each other, and their shadows
cast from the floor points towards the light; then the lens blur, the global gain (drift, flicker) and
sensor noise. Because the static scene and the bodies use the same per-pixel rays, what is drawn is where
`ground_to_pixel` (cv2.projectPoints through the same model) says it is.
"""

from __future__ import annotations

import math
import threading
import time
import zlib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import cv2
import numpy as np

from schemas.robot_model import RobotModel, robot_model
from sim import camera_bodies as bodies
from sim.camera_lens import Lens
from sim.camera_scene import SHADE_MIN, static_scene
from sim.world import CameraSpec, World

NOISE_PAD_PX = 32
NOISE_BANK = 4
NOISE_OFFSET = 64  # noise beyond ±64 grey levels is clipped
HEAD_RADIUS_M = 0.11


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
class _RobotBox:
    """A robot's body box for one frame: base centre (m), tilt (None on a flat floor), local bounds, and
    points along its 12 edges (world, m)."""

    body: RobotBody
    centre: np.ndarray
    rot: np.ndarray | None
    lo: np.ndarray
    hi: np.ndarray
    edges: np.ndarray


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


class CameraRenderer:
    """Renders one camera of a world. Build once per camera (the static scene is cast here), render often."""

    def __init__(
        self,
        world: World,
        spec: CameraSpec,
        seed: int = 0,
        supersample: int = 2,
        cancel: threading.Event | None = None,
    ) -> None:
        """Cast (or fetch from the cache) the static scene of `world` as `spec` sees it; `supersample`² rays
        per pixel antialias its edges. `seed` varies the sensor noise and flicker. Setting `cancel` during
        the cast raises `sim.camera_scene.CastCancelled`."""
        self.world = world
        self.spec = spec
        self.lens = Lens(spec)
        self.width, self.height = spec.width, spec.height
        self.eye = self.lens.eye
        light = np.asarray(world.lighting.light_direction, dtype=np.float64)
        self.light = light / np.linalg.norm(light)
        self.shadow_shift = -self.light[:2] / self.light[2] if self.light[2] < -1e-6 else None
        cam_key = zlib.crc32(spec.id.encode())
        self._seed = (int(world.seed) & 0xFFFFFFFF, cam_key, int(seed) & 0xFFFFFFFF)
        self._drift_phase = float(
            np.random.default_rng([int(world.seed) & 0xFFFFFFFF, 7]).uniform(0, 2 * np.pi)
        )
        self._person_index = {p.name: k for k, p in enumerate(world.people)}
        self.scene = static_scene(world, spec, supersample, cancel)
        self._ray_terms_cache: tuple[np.ndarray, np.ndarray] | None = None
        self._build_noise_bank()

    # The static scene, per pixel (read-only arrays; see `StaticScene`).
    static_bgr = property(lambda self: self.scene.static_bgr)
    depth_m = property(lambda self: self.scene.depth_m)
    floor_mask = property(lambda self: self.scene.floor_mask)
    valid_mask = property(lambda self: self.scene.valid_mask)
    rays = property(lambda self: self.scene.rays)
    floor_xyz = property(lambda self: self.scene.floor_xyz)

    def project(self, points_m: np.ndarray) -> np.ndarray:
        """Pixels (N, 2) of world points (N, 3) through the full camera model; NaN if not in the image."""
        return self.lens.project(points_m)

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

    def _build_noise_bank(self) -> None:
        self._noise = _noise_bank(self._seed, self.spec.noise_sigma, self.height, self.width)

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

    def _robot_box(self, body: RobotBody) -> tuple[np.ndarray, np.ndarray | None, np.ndarray, np.ndarray]:
        """Base centre (on the floor under the robot), tilt and local bounds of the robot's body box.

        The tilt (a rotation whose columns are the body's x, y, z axes in the world; None on a flat floor)
        follows the floor's mean slope under the footprint, front to back and side to side. It is drawn
        only: the robot's physics stays planar."""
        m = body.model
        if self.world.floor.bumps:
            z0, rot = _floor_pose(self.world, body)
        else:
            z0, rot = 0.0, None
        centre = np.array([body.x_m, body.y_m, z0])
        lo = np.array([-m.length_rear_m, -m.width_m / 2, 0.0], np.float32)
        hi = np.array([m.length_front_m, m.width_m / 2, m.height_m], np.float32)
        return centre, rot, lo, hi

    def _robot_boxes(self, robots: Sequence[RobotBody | None]) -> list[_RobotBox | None]:
        """Each robot's body box and the points along its edges (bounding boxes survive distortion), once
        per frame: the body and its shadow are drawn from the same box."""
        out: list[_RobotBox | None] = []
        for body in robots:
            if body is None:
                out.append(None)
                continue
            centre, rot, lo, hi = self._robot_box(body)
            edges = _edge_samples(_box_corners(centre, body.theta_rad, lo, hi, rot))
            out.append(_RobotBox(body, centre, rot, lo, hi, edges))
        return out

    def _person_shape(
        self, k: int, xy: tuple[float, float]
    ) -> tuple[float, float, tuple[float, float, float], float]:
        """Floor height, shoulder height, head centre and head radius of person k standing at xy."""
        person = self.world.people[k]
        z0 = float(self.world.floor_height_m(np.array(xy[0]), np.array(xy[1])))
        rh = HEAD_RADIUS_M * person.height_m / 1.75
        head = (float(xy[0]), float(xy[1]), z0 + person.height_m - rh)  # Python floats keep float32 maths
        return z0, z0 + person.height_m - 2 * rh, head, rh

    def _ray_terms(self) -> tuple[np.ndarray, np.ndarray]:
        """Per-pixel ray terms the upright bodies need, computed once: rx² + ry² and 1 / rz (float32)."""
        if self._ray_terms_cache is None:
            sc = self.scene
            self._ray_terms_cache = (sc.rx * sc.rx + sc.ry * sc.ry, bodies.inverse(sc.rz))
        return self._ray_terms_cache

    def _crop_rays(self, box):
        v0, v1, u0, u1 = box
        sc = self.scene
        return sc.rx[v0:v1, u0:u1], sc.ry[v0:v1, u0:u1], sc.rz[v0:v1, u0:u1]

    def _robot_colours(self, body: RobotBody, rot: np.ndarray | None = None) -> np.ndarray:
        """Colours (7, 3) of the box faces -x +x -y +y -z +z (top plate) and the top's dark front third."""
        if rot is None:
            rot = _yaw_matrix(body.theta_rad)
        # each face's normal is ± one body axis (a column of rot), so n·l is ± (rot.T @ l)
        ax_l, ay_l, az_l = (rot.T @ self.light).tolist()
        n_dot_l = (-ax_l, ax_l, -ay_l, ay_l, -az_l, az_l, az_l)
        factor = [SHADE_MIN + (1 - SHADE_MIN) * min(max(-v, 0.0), 1.0) for v in n_dot_l]
        base = np.asarray(body.color_bgr, float)
        cols = np.tile(base, (7, 1))
        cols[5] = 0.55 * base + 0.45 * 255  # a light top plate ...
        cols[6] = 40.0  # ... whose dark front third shows the heading
        return np.clip(np.rint(cols * np.asarray(factor)[:, None]), 0, 255).astype(np.uint8)

    def _draw_robot(self, rb: _RobotBox, label: int, frame: _Frame) -> None:
        body, centre, rot, lo, hi = rb.body, rb.centre, rb.rot, rb.lo, rb.hi
        box = self.lens.pixel_bbox(rb.edges)
        if box is None:
            return
        o, d = bodies.box_frame(*self.lens.eye_xyz, *self._crop_rays(box), centre, body.theta_rad, rot)
        t_near, t_far, near_x, near_y = bodies.slab(o, d, lo, hi)
        vis = (t_far >= t_near) & (t_near > bodies.EPS_M) & (t_near < frame.depth_crop(box))
        idx = np.flatnonzero(vis)
        if len(idx) == 0:
            return
        t = t_near.ravel().take(idx)
        # The entry axis is the one whose slab is entered last (x before y before z on ties). The eye is
        # one point, so on each axis it sees only the face on its side: + where it is beyond `hi`.
        axis = np.where(near_x.ravel().take(idx) == t, 0, 2 - (near_y.ravel().take(idx) == t))
        entry_face = np.array([2 * k + int(o[k] > hi[k]) for k in range(3)], np.intp)
        face = entry_face.take(axis)
        top = np.flatnonzero(face == 5)
        if len(top):  # the top plate's dark front third
            x_entry = o[0] + t.take(top) * d[0].ravel().take(idx.take(top))
            face[top[x_entry > hi[0] - 0.35 * (hi[0] - lo[0])]] = 6
        frame.paint(box, idx, t, self._robot_colours(body, rot).take(face, axis=0), label)

    def _draw_person(self, k: int, xy: tuple[float, float], frame: _Frame) -> None:
        person = self.world.people[k]
        x, y = float(xy[0]), float(xy[1])
        z0, z_shoulder, head, rh = self._person_shape(k, xy)
        r = person.radius_m
        lo, hi = np.array([-r, -r, 0]), np.array([r, r, person.height_m])
        box = self.lens.pixel_bbox(_edge_samples(_box_corners(np.array([x, y, z0]), 0.0, lo, hi)))
        if box is None:
            return
        dx, dy, dz = self._crop_rays(box)
        dxy2, inv_dz = self._ray_terms()
        v0, v1, u0, u1 = box
        t_side, t_cap = bodies.cylinder(
            *self.lens.eye_xyz, dx, dy, dz, x, y, z0, z_shoulder, r,
            dxy2=dxy2[v0:v1, u0:u1], inv_dz=inv_dz[v0:v1, u0:u1],
        )  # fmt: skip
        t_head = bodies.sphere(*self.lens.eye_xyz, dx, dy, dz, head, rh)
        t_all = np.fmin(np.fmin(t_side, t_cap), t_head)
        idx = np.flatnonzero(t_all < frame.depth_crop(box))
        if len(idx) == 0:
            return
        t = t_all.ravel()[idx]
        ex, ey, ez = self.lens.eye_xyz
        px = ex + t * dx.ravel()[idx]
        py = ey + t * dy.ravel()[idx]
        pz = ez + t * dz.ravel()[idx]
        on_head = t_head.ravel()[idx] == t
        on_side = (t_side.ravel()[idx] == t) & ~on_head
        lx, ly, lz = (float(c) for c in self.light)
        # Lambert term -n·l: shoulders face up, the side's normal is radial, the head's spherical.
        hx, hy, hz = (float(c) for c in head)
        side = -(lx * (px - x) + ly * (py - y)) / r
        on_sphere = -(lx * (px - hx) + ly * (py - hy) + lz * (pz - hz)) / rh
        lambert = np.where(on_head, on_sphere, np.where(on_side, side, np.float32(-lz)))
        shade = SHADE_MIN + (1 - SHADE_MIN) * np.clip(lambert, 0.0, 1.0)
        region = np.zeros(len(idx), np.intp)  # shirt, trousers, head
        region[on_side & (pz < z0 + 0.47 * person.height_m)] = 1
        region[on_head] = 2
        palette = np.array([person.color_bgr, (70, 50, 40), (110, 140, 190)], np.float32)
        col = palette.take(region, axis=0) * shade[:, None]
        frame.paint(box, idx, t, col, 100 + k)

    def _shadow_region(self, pts_world: np.ndarray, z_floor: float):
        """Pixel box of the floor an object bounded by `pts_world` may shadow, and its floor points."""
        ground = pts_world.copy()
        ground[:, :2] += (pts_world[:, 2:3] - z_floor) * self.shadow_shift
        ground[:, 2] = z_floor
        box = self.lens.pixel_bbox(ground, pad=3)
        if box is None:
            return None
        v0, v1, u0, u1 = box
        sc = self.scene
        return box, (sc.fx[v0:v1, u0:u1], sc.fy[v0:v1, u0:u1], sc.fz[v0:v1, u0:u1])

    def _cast_shadows(self, robots: Sequence[_RobotBox], people, frame: _Frame) -> None:
        """Darken the floor where a robot or person blocks the light (exact shadow rays from floor points).

        Floor points are NaN off the floor, so those pixels never test as shadowed."""
        to_light = tuple(float(-c) for c in self.light)
        for rb in robots:
            found = self._shadow_region(rb.edges, float(rb.centre[2]))
            if found is not None:
                box, floor = found
                o, d = bodies.box_frame(*floor, *to_light, rb.centre, rb.body.theta_rad, rb.rot)
                t_near, t_far, _, _ = bodies.slab(o, d, rb.lo, rb.hi)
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
        boxes = self._robot_boxes(robots)
        for i, rb in enumerate(boxes):
            if rb is not None:
                self._draw_robot(rb, i + 1, frame)
        for name, xy in people.items():
            if self._person_index[name] < 156:
                self._draw_person(self._person_index[name], xy, frame)
        if self.shadow_shift is not None and self.world.lighting.shadow_strength > 0:
            self._cast_shadows([rb for rb in boxes if rb is not None], people, frame)
        sigma = self.spec.blur_sigma_px
        img = frame.blurred(self.scene.blurred_bgr, sigma) if sigma > 0 else frame.img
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
        scene = cam.scene
        self.img = scene.static_bgr.copy()
        self._img_px = self.img.view("V3").reshape(-1)  # one 3-byte item per pixel: fast scatter
        self._depth = scene.depth_m
        self._painted: list[tuple[tuple[int, int, int, int], np.ndarray]] = []  # (box, depth there or inf)
        self.labels = np.zeros(scene.depth_m.shape, np.uint8)
        self.shadow = np.zeros(scene.depth_m.shape, bool)
        self._dark = scene.dark_bgr
        self._vignette = scene.vignette.reshape(-1)
        self.dirty: list[tuple[int, int, int, int]] = []  # pixel boxes changed from the static image

    def depth_crop(self, box) -> np.ndarray:
        """The z-buffer (m along the ray) inside a pixel box: the static depth, nearer where a body is
        already drawn (bodies are drawn only where nearer, so the z-buffer is the minimum of them all)."""
        v0, v1, u0, u1 = box
        crop = self._depth[v0:v1, u0:u1]
        copied = False
        for (pv0, pv1, pu0, pu1), t in self._painted:
            iv0, iv1, iu0, iu1 = max(v0, pv0), min(v1, pv1), max(u0, pu0), min(u1, pu1)
            if iv0 >= iv1 or iu0 >= iu1:
                continue
            if not copied:
                crop, copied = crop.copy(), True
            part = crop[iv0 - v0 : iv1 - v0, iu0 - u0 : iu1 - u0]
            np.minimum(part, t[iv0 - pv0 : iv1 - pv0, iu0 - pu0 : iu1 - pu0], out=part)
        return crop

    def paint(self, box, idx: np.ndarray, t: np.ndarray, col: np.ndarray, label: int) -> None:
        """Write pixels of a box (flat indices `idx` into it): colours (M, 3) 0-255, distances, a label."""
        v0, v1, u0, u1 = box
        row, colm = np.divmod(idx, u1 - u0)
        flat = (row + v0) * self.img.shape[1] + (colm + u0)
        px = np.ascontiguousarray((col * self._vignette.take(flat)[:, None] + 0.5).astype(np.uint8))
        self._img_px.put(flat, px.view("V3").reshape(-1))
        self.labels.reshape(-1).put(flat, label)
        depth = np.full((v1 - v0, u1 - u0), np.inf, np.float32)
        depth.reshape(-1).put(idx, t)
        self._painted.append((box, depth))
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
        changed = [
            (max(v0 - r, 0), min(v1 + r, h), max(u0 - r, 0), min(u1 + r, w)) for v0, v1, u0, u1 in self.dirty
        ]
        for iv0, iv1, iu0, iu1 in _merge_boxes(changed):
            cv0, cv1, cu0, cu1 = max(iv0 - r, 0), min(iv1 + r, h), max(iu0 - r, 0), min(iu1 + r, w)
            patch = cv2.GaussianBlur(self.img[cv0:cv1, cu0:cu1], (k, k), sigma_px)
            out[iv0:iv1, iu0:iu1] = patch[iv0 - cv0 : iv1 - cv0, iu0 - cu0 : iu1 - cu0]
        return out


def _merge_boxes(boxes: list[tuple[int, int, int, int]]) -> list[tuple[int, int, int, int]]:
    """Pixel boxes (v0, v1, u0, u1) with each overlapping pair replaced by its union where that is no
    larger than the two (a body and its shadow): fewer, no bigger regions to re-blur."""

    def area(b: tuple[int, int, int, int]) -> int:
        return (b[1] - b[0]) * (b[3] - b[2])

    boxes = list(boxes)
    merged = True
    while merged:
        merged = False
        for i in range(len(boxes)):
            for j in range(i + 1, len(boxes)):
                a, b = boxes[i], boxes[j]
                union = (min(a[0], b[0]), max(a[1], b[1]), min(a[2], b[2]), max(a[3], b[3]))
                if area(union) <= area(a) + area(b):
                    boxes[i] = union
                    del boxes[j]
                    merged = True
                    break
            if merged:
                break
    return boxes


_NOISE_BANKS: dict[tuple, np.ndarray] = {}
_NOISE_LOCK = threading.Lock()


def _noise_bank(seed: tuple[int, int, int], sigma: float, height: int, width: int) -> np.ndarray:
    """The read-only bank of sensor-noise images of a camera (built once per process, about 4 MB)."""
    key = (seed, float(sigma), height, width)
    with _NOISE_LOCK:
        bank = _NOISE_BANKS.get(key)
    if bank is not None:
        return bank
    rng = np.random.default_rng([*seed, 3])
    shape = (NOISE_BANK, height + NOISE_PAD_PX, width + NOISE_PAD_PX, 3)
    noise = np.rint(rng.standard_normal(shape, dtype=np.float32) * sigma) if sigma > 0 else np.zeros(shape)
    # Stored offset by NOISE_OFFSET so one cv2.addWeighted applies gain and noise: img·g + (n + 64) − 64.
    bank = np.clip(noise + NOISE_OFFSET, 0, 255).astype(np.uint8)
    bank.flags.writeable = False
    with _NOISE_LOCK:
        if len(_NOISE_BANKS) >= 8:
            _NOISE_BANKS.pop(next(iter(_NOISE_BANKS)))
        return _NOISE_BANKS.setdefault(key, bank)


_CORNER_BITS = np.array([[i >> 2 & 1, i >> 1 & 1, i & 1] for i in range(8)], dtype=np.float64)


def _yaw_matrix(yaw_rad: float) -> np.ndarray:
    """The rotation (columns: body x, y, z in the world) of a body turned by `yaw_rad` on a flat floor."""
    c, s = math.cos(yaw_rad), math.sin(yaw_rad)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def body_tilt(world: World, body: RobotBody) -> np.ndarray:
    """The rotation (columns: body x, y, z in the world) of a robot resting on the floor: its heading, and
    the floor's slope between its front and rear and between its left and right edges."""
    return _floor_pose(world, body)[1]


def _floor_pose(world: World, body: RobotBody) -> tuple[float, np.ndarray]:
    """The floor height under the robot's axle centre and `body_tilt` (one floor-height evaluation; plain
    float maths, as these are a handful of numbers per frame)."""
    m = body.model
    c, s = math.cos(body.theta_rad), math.sin(body.theta_rad)
    half_len = (m.length_front_m + m.length_rear_m) / 2
    half_wid = m.width_m / 2
    ox = (m.length_front_m - m.length_rear_m) / 2  # the footprint's centre, ahead of the axle
    fx, fy = body.x_m + ox * c, body.y_m + ox * s
    xs = np.array([body.x_m, fx + half_len * c, fx - half_len * c, fx - half_wid * s, fx + half_wid * s])
    ys = np.array([body.y_m, fy + half_len * s, fy - half_len * s, fy + half_wid * c, fy - half_wid * c])
    z0, h_front, h_rear, h_left, h_right = world.floor_height_m(xs, ys).tolist()
    ax = _unit((c, s, (h_front - h_rear) / (2 * half_len)))
    ay = (-s, c, (h_left - h_right) / (2 * half_wid))
    az = _unit(_cross(ax, ay))
    return z0, np.array([ax, _cross(az, ax), az]).T


def _cross(a: tuple[float, ...], b: tuple[float, ...]) -> tuple[float, float, float]:
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


def _unit(a: tuple[float, ...]) -> tuple[float, float, float]:
    n = math.sqrt(a[0] * a[0] + a[1] * a[1] + a[2] * a[2])
    return (a[0] / n, a[1] / n, a[2] / n)


def _box_corners(
    centre: np.ndarray, yaw: float, lo: np.ndarray, hi: np.ndarray, rot: np.ndarray | None = None
) -> np.ndarray:
    """The 8 corners (world) of a box [lo, hi] (local frame) at `centre`, yawed (or rotated by `rot`)."""
    local = np.asarray(lo, np.float64) + _CORNER_BITS * (
        np.asarray(hi, np.float64) - np.asarray(lo, np.float64)
    )
    r = _yaw_matrix(yaw) if rot is None else np.asarray(rot, np.float64)
    return np.asarray(centre, np.float64) + local @ r.T


_BOX_EDGES = [(0, 1), (2, 3), (4, 5), (6, 7), (0, 2), (1, 3), (4, 6), (5, 7), (0, 4), (1, 5), (2, 6), (3, 7)]


def _edge_weights(n: int) -> np.ndarray:
    """(12 n, 8): each row mixes two corners into a point along one of the box's edges."""
    f = np.linspace(0.0, 1.0, n)
    w = np.zeros((len(_BOX_EDGES), n, 8))
    for e, (i, j) in enumerate(_BOX_EDGES):
        w[e, :, i] += 1.0 - f
        w[e, :, j] += f
    return w.reshape(-1, 8)


_EDGE_WEIGHTS = _edge_weights(5)


def _edge_samples(corners: np.ndarray) -> np.ndarray:
    """Points along the 12 edges of a box given by `_box_corners` (so a bounding box survives distortion)."""
    return _EDGE_WEIGHTS @ corners


# ---------------------------------------------------------------------------------------------------------
# Benchmark


def bench_render(world: World, cam_index: int = 0, frames: int = 90) -> dict[str, float]:
    """Time `render` (and JPEG encoding) of one camera of `world` with its robots moving near their start
    poses and its people walking (those off stage are put at their path's mean point).

    Returns render_ms_median, render_ms_p90 (wall clock), render_cpu_ms_median (this process's CPU time:
    what the frame costs when other processes compete for the cores), encode_ms_median, precompute_s,
    width, height. The people are a `Simulation`'s of the world (they wait for its robots, which stand at
    their starts), stepped to each frame's time.
    """
    from sim.simulation import Simulation

    sim = Simulation(world)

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
        sim.step(max(0.0, t_s - sim.t_s))
        people: dict[str, tuple[float, float]] = sim.people()
        for p in world.people:  # keep everyone on stage: a walking person is part of the load measured
            if p.name not in people:
                people[p.name] = tuple(np.mean(p.path, axis=0))
        a, a_cpu = time.perf_counter(), time.process_time()
        frame = renderer.render(t_s, bodies, people)
        b, b_cpu = time.perf_counter(), time.process_time()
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
