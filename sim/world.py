"""World files (`sim/worlds/<name>.yaml`): everything the simulator knows about a site.

Only the simulator and the evaluation harness read world files. Services get the prior map (a separate file
named by `prior_map`, see `schemas.prior_map`) and robot parameter files; camera intrinsics, distortion and
poses stay here, unknown to the rest of the system.

Frames: the site's `map` frame is x right/east, y up/north, z up, metres; headings counter-clockwise from +x.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from schemas.prior_map import PriorMap, load_prior_map
from services.runtime.errors import UserError

WORLDS_DIR = Path(__file__).resolve().parent / "worlds"

Point = tuple[float, float]
Vec3 = tuple[float, float, float]


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class Solid(_Strict):
    """A closed polygon extruded to a height: an obstacle (or clutter if `in_prior_map` is false)."""

    polygon: tuple[Point, ...] = Field(min_length=3)
    height_m: float = Field(default=0.8, gt=0)
    color_bgr: tuple[int, int, int] = (90, 110, 140)
    in_prior_map: bool = True


class Wall(_Strict):
    """An interior wall polyline (each pair of consecutive points is one wall)."""

    points: tuple[Point, ...] = Field(min_length=2)
    height_m: float = Field(default=2.5, gt=0)
    thickness_m: float = Field(default=0.1, gt=0)
    color_bgr: tuple[int, int, int] = (200, 200, 195)


class Bump(_Strict):
    """A Gaussian bump (or dip, if negative) of the floor: z = height · exp(-r² / 2σ²)."""

    x_m: float
    y_m: float
    height_m: float
    sigma_m: float = Field(gt=0)


class FloorMarker(_Strict):
    """A painted disc on the floor (a tape mark or spot): a high-contrast feature at a known ground point."""

    x_m: float
    y_m: float
    radius_m: float = Field(default=0.05, gt=0)
    color_bgr: tuple[int, int, int] = (240, 240, 240)


class Floor(_Strict):
    """The floor's look and shape."""

    texture_seed: int = 1
    texture_scale_m: float = Field(default=0.05, gt=0, description="size of one texture cell")
    base_color_bgr: tuple[int, int, int] = (120, 130, 135)
    contrast: float = Field(default=25.0, ge=0)
    tile_m: float = Field(default=0.0, ge=0, description="tile grid spacing; 0 = no grid lines")
    bumps: tuple[Bump, ...] = ()
    markers: tuple[FloorMarker, ...] = ()


class Lighting(_Strict):
    """Scene lighting: a global gain that flickers and drifts, plus a directional light for shadows."""

    ambient: float = Field(default=1.0, gt=0)
    flicker_amplitude: float = Field(default=0.03, ge=0, description="relative, per frame, random")
    flicker_hz: float = Field(
        default=0.0, ge=0, description="0 = white flicker; >0 = sinusoidal mains flicker"
    )
    drift_amplitude: float = Field(default=0.08, ge=0, description="relative, slow sinusoid")
    drift_period_s: float = Field(default=120.0, gt=0)
    light_direction: Vec3 = (0.3, 0.2, -1.0)  # towards the floor; shadows fall along its x, y
    shadow_strength: float = Field(default=0.35, ge=0, le=1)


class Person(_Strict):
    """A person walking a polyline path back and forth (or looping), starting at `start_s`."""

    name: str
    path: tuple[Point, ...] = Field(min_length=2)
    speed_mps: float = Field(default=1.1, gt=0)
    start_s: float = 0.0
    pause_s: float = Field(default=20.0, ge=0, description="time off-path between passes")
    loop: bool = False
    radius_m: float = Field(default=0.22, gt=0)
    height_m: float = Field(default=1.75, gt=0)
    color_bgr: tuple[int, int, int] = (60, 60, 160)


class OdometryError(_Strict):
    """Systematic and random odometry error of a simulated robot."""

    left_wheel_scale: float = 1.01
    right_wheel_scale: float = 0.99
    track_scale: float = 1.02
    slip_sigma: float = Field(default=0.01, ge=0, description="relative per-step wheel slip")


class SonarBehaviour(_Strict):
    """How a simulated robot's sonar ring fires and errs (see sim/sonar.py)."""

    cycle_ms: float = Field(
        default=40.0, gt=0, description="one transducer per array per cycle (ARCOS default)"
    )
    rays: int = Field(default=7, ge=1, le=31, description="rays sampled across the beam cone")
    sigma_m: float = Field(default=0.01, ge=0, description="range noise, absolute part")
    sigma_rel: float = Field(default=0.01, ge=0, description="range noise, relative part")
    max_incidence_rad: float = Field(default=0.87, gt=0, description="beyond this a surface reflects away")
    p_max_range: float = Field(default=0.02, ge=0, le=1, description="chance of a lost echo (max range)")
    p_short: float = Field(default=0.005, ge=0, le=1, description="chance of a crosstalk (random short) echo")


class RobotSpec(_Strict):
    """A robot in the world."""

    id: str
    model: str = "p3dx"
    start: tuple[float, float, float] = (1.0, 1.0, 0.0)  # x m, y m, theta rad
    port: int = Field(default=8101, ge=1, le=65535)
    odometry_error: OdometryError = OdometryError()
    color_bgr: tuple[int, int, int] = (30, 40, 200)
    watchdog_ms: int = Field(default=2000, ge=0, description="stop when no command for this long; 0 = off")
    sonar: SonarBehaviour = SonarBehaviour()


class CameraSpec(_Strict):
    """A fixed camera: intrinsics, distortion (OpenCV's k1 k2 p1 p2 k3) and a 6-DoF pose."""

    id: str
    width: int = Field(default=640, gt=0)
    height: int = Field(default=480, gt=0)
    fps: float = Field(default=15.0, gt=0)
    fx: float = 520.0
    fy: float = 520.0
    cx: float | None = None  # default: image centre
    cy: float | None = None
    distortion: tuple[float, float, float, float, float] = (0.0, 0.0, 0.0, 0.0, 0.0)
    position_m: Vec3
    look_at_m: Vec3
    roll_rad: float = 0.0
    noise_sigma: float = Field(default=2.0, ge=0, description="sensor noise, grey levels")
    jpeg_quality: int = Field(default=85, ge=10, le=100)
    blur_sigma_px: float = Field(default=0.5, ge=0, le=3, description="optical blur (Gaussian), pixels")
    vignetting: float = Field(default=0.2, ge=0, lt=1, description="relative darkening at the image corners")

    def camera_matrix(self) -> np.ndarray:
        """The 3 × 3 intrinsic matrix K."""
        cx = self.width / 2 if self.cx is None else self.cx
        cy = self.height / 2 if self.cy is None else self.cy
        return np.array([[self.fx, 0, cx], [0, self.fy, cy], [0, 0, 1]], dtype=np.float64)

    def world_to_camera(self) -> tuple[np.ndarray, np.ndarray]:
        """(R, t) with p_cam = R @ p_world + t; camera looks along +z, x right, y down (OpenCV)."""
        eye = np.asarray(self.position_m, dtype=np.float64)
        forward = np.asarray(self.look_at_m, dtype=np.float64) - eye
        forward /= np.linalg.norm(forward)
        up = np.array([0.0, 0.0, 1.0])
        if abs(float(forward @ up)) > 0.999:
            up = np.array([0.0, 1.0, 0.0])
        right = np.cross(forward, up)
        right /= np.linalg.norm(right)
        down = np.cross(forward, right)
        c, s = math.cos(self.roll_rad), math.sin(self.roll_rad)
        right, down = c * right + s * down, -s * right + c * down
        rotation = np.stack([right, down, forward])
        return rotation, -rotation @ eye


class World(_Strict):
    """A simulated site."""

    name: str
    prior_map: str = Field(description="prior map file, relative to the world file")
    seed: int = 0
    outline: tuple[Point, ...] = Field(min_length=3, description="the outer walls, a closed polygon")
    outline_height_m: float = 2.5
    outline_color_bgr: tuple[int, int, int] = (200, 200, 195)
    walls: tuple[Wall, ...] = ()
    solids: tuple[Solid, ...] = ()
    floor: Floor = Floor()
    lighting: Lighting = Lighting()
    people: tuple[Person, ...] = ()
    robots: tuple[RobotSpec, ...] = Field(min_length=1)
    cameras: tuple[CameraSpec, ...] = ()
    http_port: int = Field(default=8180, ge=1, le=65535, description="MJPEG server port")
    source_path: str | None = Field(default=None, exclude=True)

    def load_prior_map(self) -> PriorMap:
        """The prior map file beside this world."""
        base = Path(self.source_path).parent if self.source_path else WORLDS_DIR
        return load_prior_map(base / self.prior_map)

    def make_prior_map(self) -> PriorMap:
        """The floor plan a site would have: outline, walls and the solids marked `in_prior_map`."""
        return PriorMap(
            name=self.name,
            outline=self.outline,
            walls=tuple(w.points for w in self.walls),
            obstacles=tuple(s.polygon for s in self.solids if s.in_prior_map),
        )

    def floor_height_m(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Floor height z at the given points (0 on flat floor)."""
        z = np.zeros(np.broadcast(x, y).shape)
        for b in self.floor.bumps:
            z = z + b.height_m * np.exp(-((x - b.x_m) ** 2 + (y - b.y_m) ** 2) / (2 * b.sigma_m**2))
        return z


def load_world(name_or_path: str | Path) -> World:
    """A world by shipped name (`paper`, `office`, `hall`) or by path to any world file, checked for types
    and for meaning (`sim.world_check`). Raises UserError, one line per problem naming the file, the item
    and the fix."""
    from services.runtime.settings import read_yaml_mapping
    from services.runtime.settings_check import load_model_file
    from sim.world_check import world_problems

    path = Path(name_or_path)
    if not path.suffix:
        path = WORLDS_DIR / f"{name_or_path}.yaml"
    if not path.exists():
        known = ", ".join(sorted(p.stem for p in WORLDS_DIR.glob("*.yaml") if ".map" not in p.name))
        raise UserError(f"no world {str(name_or_path)!r}: give a shipped one ({known}) or a world file")
    data = read_yaml_mapping(path)
    data["source_path"] = str(path.resolve())
    world = load_model_file(path, World, "world field", data)
    problems = world_problems(world)
    if problems:
        raise UserError([f"{path}: {line}" for line in problems])
    return world
