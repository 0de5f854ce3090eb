"""Every message on the bus, one pydantic model per kind.

Conventions (see README "The contract"):
- SI units on the bus: metres, radians, seconds, m/s, rad/s; pixels as (u, v) = (column, row) in the camera's
  own resolution, origin at the top-left pixel's centre.
- `stamp_ns` is the moment the message describes (sensor time), in nanoseconds. Cores take time from it.
- Each model has a `type` field fixed to its name and version (e.g. "intercept.Pose/1"): a payload of another
  schema fails validation even when its fields happen to overlap.
- Non-finite floats (NaN, inf) and unknown fields are rejected.
- `CameraFrame` travels as binary (a small JSON header plus raw or JPEG pixels); everything else as JSON.
"""

from __future__ import annotations

import json
import struct
from enum import StrEnum
from typing import Annotated, ClassVar, Literal, Self

from pydantic import BaseModel, ConfigDict, Field

Stamp = Annotated[int, Field(ge=0, description="sensor time, ns")]
Id = Annotated[str, Field(min_length=1, max_length=64, pattern=r"^[A-Za-z0-9_\-]+$")]
Pixel = tuple[float, float]
GroundPoint = tuple[float, float]


class Message(BaseModel):
    """Base of every bus message: strict, finite, versioned, stamped."""

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False, frozen=True)

    stamp_ns: Stamp

    def encode(self) -> bytes:
        """The payload bytes for the bus."""
        return self.__pydantic_serializer__.to_json(self)

    @classmethod
    def decode(cls, payload: bytes) -> Self:
        """Validate payload bytes into a message; raises `pydantic.ValidationError` or `ValueError`."""
        return cls.model_validate_json(payload)

    @classmethod
    def schema_name(cls) -> str:
        """The message's name and version, e.g. `intercept.Pose/1`."""
        return cls.model_fields["type"].default


# ---------------------------------------------------------------------------------------------- camera


class PixelFormat(StrEnum):
    BGR8 = "bgr8"
    GRAY8 = "gray8"
    JPEG = "jpeg"


class CameraFrame(Message):
    """One image from a camera. Binary on the bus: `ICF1` + u32 header length + header JSON + pixels."""

    MAGIC: ClassVar[bytes] = b"ICF1"
    type: Literal["intercept.CameraFrame/1"] = "intercept.CameraFrame/1"
    cam_id: Id
    seq: int = Field(ge=0)
    width: int = Field(gt=0, le=8192)
    height: int = Field(gt=0, le=8192)
    pixel_format: PixelFormat
    pixels: bytes = Field(default=b"", exclude=True, repr=False)

    def encode(self) -> bytes:
        header = self.__pydantic_serializer__.to_json(self)
        return b"".join((self.MAGIC, struct.pack("<I", len(header)), header, self.pixels))

    @classmethod
    def decode(cls, payload: bytes) -> CameraFrame:
        view = memoryview(payload)
        if len(view) < 8 or bytes(view[:4]) != cls.MAGIC:
            raise ValueError("not a CameraFrame (bad magic)")
        (n,) = struct.unpack_from("<I", view, 4)
        if n > 4096 or 8 + n > len(view):
            raise ValueError("CameraFrame header length out of range")
        header = json.loads(bytes(view[8 : 8 + n]))
        if not isinstance(header, dict):
            raise ValueError("CameraFrame header is not an object")
        frame = cls.model_validate({**header, "pixels": bytes(view[8 + n :])})
        if frame.pixel_format is not PixelFormat.JPEG:
            channels = 3 if frame.pixel_format is PixelFormat.BGR8 else 1
            if len(frame.pixels) != frame.width * frame.height * channels:
                raise ValueError(
                    f"CameraFrame pixel bytes {len(frame.pixels)} != {frame.width}x{frame.height}x{channels}"
                )
        return frame


class Blob(BaseModel):
    """A connected foreground region in one frame."""

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False, frozen=True)

    track_id: int = Field(ge=0, description="persists across frames while the blob is tracked")
    area_px: int = Field(ge=0)
    bbox: tuple[int, int, int, int] = Field(description="x, y, width, height in pixels")
    centroid: Pixel
    contact: Pixel = Field(description="ground-contact point: the blob's lowest point along image-down")
    robot_score: float = Field(default=0.0, ge=0, le=1)


class RobotSighting(BaseModel):
    """Which blob the detector takes to be the robot, and how sure it is."""

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False, frozen=True)

    track_id: int = Field(ge=0)
    robot_id: Id | None = None
    contact: Pixel
    confidence: float = Field(ge=0, le=1)
    confident: bool = Field(
        description="confidence passed the detector's gate; the mapping store uses only these"
    )


class Detections(Message):
    """All blobs of one frame, with the robot blob marked."""

    type: Literal["intercept.Detections/1"] = "intercept.Detections/1"
    cam_id: Id
    frame_seq: int = Field(ge=0)
    width: int = Field(gt=0)
    height: int = Field(gt=0)
    model_state: Literal["learning", "ready"]
    foreground_frac: float = Field(ge=0, le=1)
    blobs: tuple[Blob, ...] = ()
    robot: RobotSighting | None = Field(default=None, description="the most confident sighting (of `robots`)")
    robots: tuple[RobotSighting, ...] = Field(
        default=(), description="one sighting per robot found in this frame (several robots can be in view)"
    )


class DetectorCommand(Message):
    """An operator command to a detector (e.g. relearn the background now)."""

    type: Literal["intercept.DetectorCommand/1"] = "intercept.DetectorCommand/1"
    cam_id: Id
    action: Literal["relearn"]


# ---------------------------------------------------------------------------------------------- robot


class Odometry(Message):
    """The robot's own dead-reckoned state, from one SIP."""

    type: Literal["intercept.Odometry/1"] = "intercept.Odometry/1"
    robot_id: Id
    x_m: float
    y_m: float
    theta_rad: float
    v_mps: float
    omega_radps: float
    left_stall: bool = False
    right_stall: bool = False
    front_bumpers: int = Field(default=0, ge=0, le=0xFF, description="bitmask, bit 0 = bumper 1")
    rear_bumpers: int = Field(default=0, ge=0, le=0xFF)
    battery_v: float = Field(default=0.0, ge=0)
    motors_enabled: bool = False
    estop_pressed: bool = False


class Sonar(Message):
    """The sonar readings that are new in one SIP."""

    type: Literal["intercept.Sonar/1"] = "intercept.Sonar/1"
    robot_id: Id
    ranges_m: dict[int, Annotated[float, Field(ge=0)]] = Field(description="sonar number -> range")
    max_range_m: float = Field(gt=0)


class VelocityCommand(Message):
    """A velocity set-point for a robot's base."""

    type: Literal["intercept.VelocityCommand/1"] = "intercept.VelocityCommand/1"
    robot_id: Id
    v_mps: float
    omega_radps: float
    source: str = Field(default="navigator", max_length=64)


class EStop(Message):
    """Emergency stop: engaged overrides every velocity command until a message with engaged=false."""

    type: Literal["intercept.EStop/1"] = "intercept.EStop/1"
    robot_id: Id | Literal["*"] = "*"
    engaged: bool
    source: str = Field(max_length=64)
    reason: str = Field(default="", max_length=256)


# ---------------------------------------------------------------------------------------------- localizer


class PoseEstimate(Message):
    """The localizer's estimate of a robot's pose on the prior map."""

    type: Literal["intercept.Pose/1"] = "intercept.Pose/1"
    robot_id: Id
    map_id: str = Field(max_length=64)
    x_m: float
    y_m: float
    theta_rad: float
    covariance: tuple[float, float, float, float, float, float, float, float, float] = Field(
        description="3 x 3 row-major over (x m, y m, theta rad)"
    )
    converged: bool
    confidence: float = Field(ge=0, le=1)
    n_particles: int = Field(ge=0)


class ParticleCloud(Message):
    """A downsampled particle cloud, for display."""

    type: Literal["intercept.ParticleCloud/1"] = "intercept.ParticleCloud/1"
    robot_id: Id
    particles: tuple[tuple[float, float, float], ...] = Field(description="x m, y m, theta rad")
    weights: tuple[Annotated[float, Field(ge=0)], ...] = ()


# ---------------------------------------------------------------------------------------------- mapping store


class CorrespondenceSample(Message):
    """One stored (pixel ↔ ground) pair, as the mapping store accepted it."""

    type: Literal["intercept.Correspondence/1"] = "intercept.Correspondence/1"
    cam_id: Id
    robot_id: Id
    pixel: Pixel
    ground: GroundPoint
    pose_confidence: float = Field(ge=0, le=1)
    blob_confidence: float = Field(ge=0, le=1)
    sample_id: int = Field(ge=0)


class LookupRequest(Message):
    """A query to a camera's table: pixel → ground, or ground → pixel."""

    type: Literal["intercept.LookupRequest/1"] = "intercept.LookupRequest/1"
    cam_id: Id
    direction: Literal["pixel_to_ground", "ground_to_pixel"]
    point: tuple[float, float] = Field(description="pixel (u, v) or ground (x m, y m)")
    method: Literal["default", "buckets", "fitted"] = "default"
    robot_heading_rad: float | None = Field(
        default=None,
        description="ground_to_pixel only: `point` is a robot's centre with this heading, and the answer is "
        "where that robot's ground-contact point appears (the near edge of its footprint)",
    )
    robot_id: Id | None = Field(default=None, description="with robot_heading_rad: whose footprint")


class LookupReply(Message):
    """The answer to a lookup; `known` false means outside what the table covers (a `provisional` point at most)."""

    type: Literal["intercept.LookupReply/1"] = "intercept.LookupReply/1"
    cam_id: Id
    direction: Literal["pixel_to_ground", "ground_to_pixel"]
    query: tuple[float, float]
    known: bool
    point: tuple[float, float] | None = None
    uncertainty: float | None = Field(default=None, ge=0, description="1-sigma, metres or pixels")
    method: str = ""
    reason: str = ""
    provisional: bool = Field(
        default=False,
        description="with known false: `point` is the table's extrapolation beyond its covered area, good enough "
        "to drive towards while the table fills; ask again as the robot gets closer",
    )
    learnable: bool = Field(
        default=False,
        description="with known false: the table cannot answer yet but may once the camera has seen the robot "
        "there (not learned yet, outside the covered area); false for bad queries",
    )
    seen: bool = Field(
        default=False,
        description="ground_to_pixel: the camera has seen the robot near this point, whether or not the table "
        "answers it yet (its view reaches here)",
    )
    seen_near: tuple[tuple[float, float], ...] = Field(
        default=(),
        max_length=64,
        description="pixel_to_ground, learnable: where the camera saw the robot (ground, metres) at the pixels "
        "nearest the query, nearest first: where to go to teach the table this pixel",
    )
    err_est_m: float | None = Field(
        default=None,
        ge=0,
        description="the table's own estimate of its error in the image region of the pixel (the query's, or "
        "the answer's), metres: the median distance between its answers and fresh sightings there before it "
        "learned them; null while it has too few",
    )


class Coverage(Message):
    """Which parts of a camera's image the table answers, on a coarse grid of cells."""

    type: Literal["intercept.Coverage/1"] = "intercept.Coverage/1"
    cam_id: Id
    width: int = Field(gt=0)
    height: int = Field(gt=0)
    cell_px: int = Field(gt=0)
    cols: int = Field(gt=0)
    rows: int = Field(gt=0)
    quality: tuple[Annotated[float, Field(ge=0, le=1)], ...] = Field(
        description="row-major cols x rows; 0 = unanswerable, 1 = well covered"
    )
    samples: int = Field(ge=0)
    covered_frac: float = Field(ge=0, le=1)
    err_est_m: tuple[Annotated[float, Field(ge=0)] | None, ...] = Field(
        default=(),
        description="row-major cols x rows like quality: the table's own error estimate in each cell's image "
        "region, metres (null: too few fresh sightings there)",
    )
    err_est_m_median: float | None = Field(
        default=None, ge=0, description="the median of the regions' error estimates, metres"
    )


# ---------------------------------------------------------------------------------------------- navigation


class TargetSource(StrEnum):
    OPERATOR = "operator"
    ALARM = "alarm"
    CLI = "cli"
    DETECTOR = "detector"


class Target(Message):
    """A place to go, as a pixel of a camera's image."""

    type: Literal["intercept.Target/1"] = "intercept.Target/1"
    target_id: str = Field(min_length=1, max_length=64)
    cam_id: Id
    pixel: Pixel
    source: TargetSource
    track_id: int | None = Field(default=None, ge=0)
    robot_id: Id | None = Field(default=None, description="a particular robot, or any")
    cancel: bool = False


class Goal(BaseModel):
    """A target turned into a ground point."""

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False, frozen=True)

    target_id: str
    cam_id: Id
    pixel: Pixel
    x_m: float
    y_m: float
    uncertainty_m: float = Field(ge=0)
    method: str
    provisional: bool = Field(
        default=False, description="the table's extrapolation, refined as the robot drives towards it"
    )


class NavMode(StrEnum):
    IDLE = "idle"
    WANDER = "wander"
    APPROACH = "approach"
    AVOID = "avoid"
    ESTOP = "estop"


class NavigatorState(Message):
    """What a robot's navigator is doing."""

    type: Literal["intercept.NavigatorState/1"] = "intercept.NavigatorState/1"
    robot_id: Id
    mode: NavMode
    goal: Goal | None = None
    path: tuple[tuple[float, float], ...] = ()
    remaining_m: float | None = Field(default=None, ge=0)
    localized: bool = False
    explored_frac: float = Field(default=0.0, ge=0, le=1)


# ---------------------------------------------------------------------------------------------- events, health


class EventKind(StrEnum):
    GOAL_ACCEPTED = "goal_accepted"
    GOAL_REJECTED = "goal_rejected"
    GOAL_REACHED = "goal_reached"
    GOAL_ABORTED = "goal_aborted"
    GOAL_HELD = "goal_held"  # the camera's table cannot answer the target yet: kept while the robot learns it
    CAMERA_FAULT = "camera_fault"
    CAMERA_OK = "camera_ok"
    ROBOT_FAULT = "robot_fault"
    ROBOT_OK = "robot_ok"
    ESTOP = "estop"
    INTRUDER_SEEN = "intruder_seen"
    LOCALIZATION_LOST = "localization_lost"
    LOCALIZATION_OK = "localization_ok"
    SERVICE_FAILED = "service_failed"  # the launcher stopped restarting a service: its settings do not pass


class Event(Message):
    """Something a person or an external alarm system should know about."""

    type: Literal["intercept.Event/1"] = "intercept.Event/1"
    kind: EventKind
    severity: Literal["info", "warning", "alarm"] = "info"
    service: str = Field(max_length=64)
    instance_id: str = Field(max_length=64)
    text: str = Field(max_length=1024)
    cam_id: Id | None = None
    robot_id: Id | None = None
    target_id: str | None = Field(default=None, max_length=64)
    track_id: int | None = None
    pixel: Pixel | None = None
    ground: GroundPoint | None = None


class Health(Message):
    """A service instance's periodic health report."""

    type: Literal["intercept.Health/1"] = "intercept.Health/1"
    service: str = Field(max_length=64)
    instance_id: str = Field(max_length=64)
    pid: int = Field(ge=0)
    uptime_s: float = Field(ge=0)
    received: int = Field(ge=0)
    published: int = Field(ge=0)
    dropped: int = Field(ge=0)
    errors: int = Field(ge=0)
    last_input_age_s: float | None = Field(default=None, ge=0)
    drop_reasons: dict[str, int] = Field(default_factory=dict)
    status: Literal["ok", "degraded", "fault"] = "ok"
    detail: str = Field(default="", max_length=1024)
    inputs: tuple[str, ...] = Field(default=(), description="key expressions the instance subscribes to")


# ---------------------------------------------------------------------------------------------- simulator truth


class TruthRobot(Message):
    """Simulator ground truth: a robot's true pose (evaluation only)."""

    type: Literal["intercept.TruthRobot/1"] = "intercept.TruthRobot/1"
    robot_id: Id
    x_m: float
    y_m: float
    theta_rad: float
    v_mps: float
    omega_radps: float
    stalled: bool


class TruthPeople(Message):
    """Simulator ground truth: where the people are (evaluation only)."""

    type: Literal["intercept.TruthPeople/1"] = "intercept.TruthPeople/1"
    people: dict[str, tuple[float, float]] = Field(default_factory=dict, description="name -> x m, y m")


class TruthMaskRequest(Message):
    """Ask the simulator for a camera's true foreground mask (evaluation only)."""

    type: Literal["intercept.TruthMaskRequest/1"] = "intercept.TruthMaskRequest/1"
    cam_id: Id
    frame_stamp_ns: int | None = Field(
        default=None,
        ge=0,
        description="the newest frame served at or before this time (ns, wall clock; a camera client's "
        "receive stamp); None: the newest frame",
    )


class TruthMask(Message):
    """Simulator ground truth: which pixels of one rendered frame show a robot or a person (evaluation only).

    `stamp_ns` is when the frame's scene was sampled (wall clock, as the truth poses); with `known` false
    (no such frame) the image fields are empty and `reason` says why."""

    type: Literal["intercept.TruthMask/1"] = "intercept.TruthMask/1"
    cam_id: Id
    known: bool
    reason: str = Field(default="", max_length=1024)
    sim_t_s: float | None = Field(default=None, ge=0, description="the frame's sim time, s")
    width: int = Field(default=0, ge=0, le=8192)
    height: int = Field(default=0, ge=0, le=8192)
    labels_png: str = Field(
        default="",
        description="base64 of an 8-bit PNG, one label per pixel: 0 background, 1..99 the world's robot "
        "index + 1, 100 + k the world's person k; shadows are background",
    )
    legend: dict[int, str] = Field(
        default_factory=dict, description="label -> 'robot:<id>' or 'person:<name>', for labels in the frame"
    )


class TruthGroundPixelRequest(Message):
    """Ask the simulator where ground points appear in a camera's image (evaluation only)."""

    type: Literal["intercept.TruthGroundPixelRequest/1"] = "intercept.TruthGroundPixelRequest/1"
    cam_id: Id
    points: tuple[GroundPoint, ...] = Field(min_length=1, max_length=10000, description="x m, y m")


class TruthGroundPixels(Message):
    """Simulator ground truth: the true pixel of each asked ground point (evaluation only)."""

    type: Literal["intercept.TruthGroundPixels/1"] = "intercept.TruthGroundPixels/1"
    cam_id: Id
    width: int = Field(gt=0, le=8192)
    height: int = Field(gt=0, le=8192)
    points: tuple[GroundPoint, ...]
    pixels: tuple[Pixel | None, ...] = Field(
        description="through the full lens model, on the floor (bumps included); None: outside the image"
    )
    visible: tuple[bool, ...] = Field(
        description="in the image and not hidden by walls or solids (moving bodies are not considered)"
    )


ALL_MESSAGES: tuple[type[Message], ...] = (
    CameraFrame,
    Detections,
    DetectorCommand,
    Odometry,
    Sonar,
    VelocityCommand,
    EStop,
    PoseEstimate,
    ParticleCloud,
    CorrespondenceSample,
    LookupRequest,
    LookupReply,
    Coverage,
    Target,
    NavigatorState,
    Event,
    Health,
    TruthRobot,
    TruthPeople,
    TruthMaskRequest,
    TruthMask,
    TruthGroundPixelRequest,
    TruthGroundPixels,
)
