"""Robot parameter files (`deploy/robots/<model>.yaml`): what the bridge, localizer, navigator and
simulator know about a robot model.

Values come from ARIA's `params/*.p` (see ../shared/reference/arcos-protocol.md §8). Lengths on the bus are
SI; the conversion factors are the robot's native units and only the bridge (and the simulated robot) use them.
"""

from __future__ import annotations

import math
from functools import cache
from pathlib import Path

import yaml
from pydantic import BaseModel, ConfigDict, Field

ROBOTS_DIR = Path(__file__).resolve().parent.parent / "deploy" / "robots"


class SonarUnit(BaseModel):
    """One sonar transducer in the robot frame (+x forward, +y left, angles counter-clockwise)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    index: int = Field(ge=0, le=31)
    x_m: float
    y_m: float
    heading_rad: float


class RobotModel(BaseModel):
    """A robot model's parameters, as in a parameter file."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    name: str
    robot_class: str = "Pioneer"
    subclass: str
    # Conversion factors, ARCOS native units (ARIA names).
    angle_conv_rad_per_unit: float = 0.001534
    dist_conv_mm_per_unit: float
    vel_conv: float = 1.0
    range_conv_mm_per_unit: float = 1.0
    diff_conv: float = 0.0056
    vel2_divisor_mm_s: float = 20.0
    # Body.
    radius_m: float = 0.25
    width_m: float = 0.425
    length_m: float = 0.511
    length_front_m: float = 0.210
    length_rear_m: float = 0.301
    height_m: float = 0.237
    wheel_base_m: float = 0.357
    # Limits (the firmware/ARIA absolute maxima and the values we drive with).
    max_vel_mps: float = 2.2
    max_rot_vel_radps: float = math.radians(500)
    cruise_vel_mps: float = 0.4
    cruise_rot_vel_radps: float = math.radians(60)
    trans_accel_mps2: float = 0.3
    trans_decel_mps2: float = 0.3
    rot_accel_radps2: float = math.radians(100)
    rot_decel_radps2: float = math.radians(100)
    # Sonar.
    sonar_max_range_m: float = 4.335
    sonar_min_range_m: float = 0.1
    sonar_cone_rad: float = math.radians(25)
    sonars: tuple[SonarUnit, ...]

    def front_sonars(self) -> tuple[SonarUnit, ...]:
        """The 8 front sonars (indices 0-7), the ones the method's localizer uses."""
        return tuple(s for s in self.sonars if s.index < 8)


def load_robot_model(path: str | Path) -> RobotModel:
    """Read a robot parameter file (YAML)."""
    with open(path, encoding="utf-8") as f:
        return RobotModel.model_validate(yaml.safe_load(f))


def robot_model_path(name: str, base_dir: Path | None = None) -> Path:
    """The parameter file a model stands for: a name (`p3dx`: deploy/robots/p3dx.yaml) or a path to a
    `.yaml` file (relative to `base_dir`, default the working directory). FileNotFoundError when none."""
    candidate = Path(name)
    if base_dir is not None and not candidate.is_absolute():
        candidate = base_dir / candidate
    if candidate.suffix in (".yaml", ".yml") and candidate.exists():
        return candidate
    path = ROBOTS_DIR / f"{name}.yaml"
    if not path.exists():
        known = ", ".join(sorted(p.stem for p in ROBOTS_DIR.glob("*.yaml")))
        raise FileNotFoundError(f"no robot parameter file for model {name!r} (known: {known}; or a path)")
    return path


@cache
def robot_model(name: str) -> RobotModel:
    """The shipped parameter file for a model name (`p3dx`, `p2dx`, `p3dx-sh`) or a path to a file."""
    return load_robot_model(robot_model_path(name))
