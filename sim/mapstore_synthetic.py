"""A known camera over a flat floor, for tests and the benchmark: truth to measure the tables against.

Uses the simulator's camera description (`sim.world.CameraSpec`) and OpenCV's projection with distortion.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import cv2
import numpy as np

from schemas.messages import Detections, Message, PoseEstimate, RobotSighting
from services.mapstore.direction import Footprint
from sim.world import CameraSpec


def demo_camera(cam_id: str = "cam0", position_m=(-0.8, -0.8, 3.0), look_at_m=(4.0, 3.0, 0.0)) -> CameraSpec:
    """A 640 x 480 camera with noticeable barrel distortion, high in a corner of an 8 m x 6 m room."""
    return CameraSpec(
        id=cam_id,
        fx=430.0,
        fy=430.0,
        distortion=(-0.30, 0.10, 0.001, -0.001, -0.015),
        position_m=position_m,
        look_at_m=look_at_m,
    )


def project(cam: CameraSpec, xyz: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """World points (N x 3, metres) → (N x 2 pixels, N bool in front of the camera and inside the image)."""
    r, t = cam.world_to_camera()
    pc = xyz @ r.T + t
    rvec, _ = cv2.Rodrigues(r)
    uv, _ = cv2.projectPoints(xyz.astype(np.float64), rvec, t, cam.camera_matrix(), np.array(cam.distortion))
    uv = uv.reshape(-1, 2)
    # Points far off-axis fold back under strong distortion; accept only a sane field of view.
    k = cam.camera_matrix()
    xn = pc[:, 0] / np.maximum(pc[:, 2], 1e-9)
    yn = pc[:, 1] / np.maximum(pc[:, 2], 1e-9)
    fov_ok = (np.abs(xn) < 1.1 * cam.width / 2 / k[0, 0]) & (np.abs(yn) < 1.1 * cam.height / 2 / k[1, 1])
    ok = (pc[:, 2] > 0.1) & fov_ok & (uv[:, 0] >= 0) & (uv[:, 0] < cam.width) & (uv[:, 1] >= 0)
    ok &= uv[:, 1] < cam.height
    return uv, ok


def pixel_to_floor(cam: CameraSpec, uv: np.ndarray) -> np.ndarray:
    """True floor point (z = 0) seen by each pixel (N x 2 → N x 2 metres; NaN above the horizon)."""
    r, t = cam.world_to_camera()
    crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-12)
    n = cv2.undistortPoints(
        uv.reshape(-1, 1, 2).astype(np.float64), cam.camera_matrix(), np.array(cam.distortion), criteria=crit
    ).reshape(-1, 2)
    rays = np.column_stack([n, np.ones(len(n))]) @ r  # camera → world directions (R^T d)
    eye = -r.T @ t
    s = -eye[2] / rays[:, 2]
    out = eye[:2] + s[:, None] * rays[:, :2]
    out[s <= 0] = np.nan
    return out


def contact_pixels(cam: CameraSpec, poses: np.ndarray, fp: Footprint) -> tuple[np.ndarray, np.ndarray]:
    """Each robot footprint's ground-contact pixel, as a detector finds it, and whether it is all in view.

    poses: N x 3 (x, y, theta). The footprint's outline (a box, or a circle) on the floor is projected; the
    contact is the mean of its points on the lowest image row (within 1 px of the largest v).
    """
    if fp.box:
        c = fp.corners()
        t = np.linspace(0, 1, 40, endpoint=False)
        outline = np.concatenate([c[i] + t[:, None] * (c[(i + 1) % 4] - c[i]) for i in range(4)])
    else:
        ang = np.linspace(0, 2 * np.pi, 160, endpoint=False)
        outline = np.column_stack([np.cos(ang), np.sin(ang)]) * fp.radius_m
    co, si = np.cos(poses[:, 2])[:, None], np.sin(poses[:, 2])[:, None]
    wx = poses[:, :1] + co * outline[None, :, 0] - si * outline[None, :, 1]
    wy = poses[:, 1:2] + si * outline[None, :, 0] + co * outline[None, :, 1]
    pts = np.column_stack([wx.ravel(), wy.ravel(), np.zeros(wx.size)])
    uv, ok = project(cam, pts)
    uv = uv.reshape(len(poses), outline.shape[0], 2)
    ok = ok.reshape(len(poses), outline.shape[0]).all(axis=1)
    low = uv[:, :, 1] >= uv[:, :, 1].max(axis=1, keepdims=True) - 1.0
    contact = np.column_stack(
        [(uv[:, :, 0] * low).sum(axis=1) / low.sum(axis=1), (uv[:, :, 1] * low).sum(axis=1) / low.sum(axis=1)]
    )
    return contact, ok


def wander(
    n: int,
    dt_s: float = 1 / 15,
    speed_mps: float = 0.35,
    bounds=(0.3, 7.7, 0.3, 5.7),
    seed: int = 0,
) -> np.ndarray:
    """A smooth random wander: N robot poses (N x 3: x m, y m, heading rad), turning back at the bounds."""
    rng = np.random.default_rng(seed)
    x0, x1, y0, y1 = bounds
    p = np.array([(x0 + x1) / 2, (y0 + y1) / 2])
    th = rng.uniform(0, 2 * np.pi)
    out = np.empty((n, 3))
    for i in range(n):
        th += rng.normal(0, 0.25)
        q = p + speed_mps * dt_s * np.array([np.cos(th), np.sin(th)])
        if not (x0 < q[0] < x1 and y0 < q[1] < y1):
            th = np.arctan2((y0 + y1) / 2 - p[1], (x0 + x1) / 2 - p[0]) + rng.normal(0, 0.5)
            q = p + speed_mps * dt_s * np.array([np.cos(th), np.sin(th)])
        p = q
        out[i] = (p[0], p[1], math.remainder(th, math.tau))
    return out


def floor_pixels(
    cam: CameraSpec, step_px: int = 8, bounds=(0.3, 7.7, 0.3, 5.7)
) -> tuple[np.ndarray, np.ndarray]:
    """A grid of pixels that see the floor inside `bounds`, with their true floor points."""
    us, vs = np.meshgrid(
        np.arange(step_px / 2, cam.width, step_px), np.arange(step_px / 2, cam.height, step_px)
    )
    uv = np.column_stack([us.ravel(), vs.ravel()])
    xy = pixel_to_floor(cam, uv)
    x0, x1, y0, y1 = bounds
    ok = np.isfinite(xy).all(axis=1)
    ok[ok] = (xy[ok, 0] > x0) & (xy[ok, 0] < x1) & (xy[ok, 1] > y0) & (xy[ok, 1] < y1)
    return uv[ok], xy[ok]


def feed(
    cam: CameraSpec | Sequence[CameraSpec],
    n: int = 4500,
    seed: int = 0,
    dt_s: float = 1 / 15,
    pixel_sigma: float = 0.7,
    pose_sigma_m: float = 0.01,
    wrong_frac: float = 0.0,
    robot_id: str = "r1",
    footprint: Footprint | None = None,
    t0_ns: int = 1_000_000_000,
    bounds=(0.3, 7.7, 0.3, 5.7),
) -> tuple[list[Message], np.ndarray]:
    """Poses and detections of a robot wandering in view of one or more cameras: (messages, N x 3 poses).

    Each frame has a pose (centre + noise, heading + noise, converged) and, when the whole footprint (the
    p3dx box by default) is in view, a confident sighting at its contact pixel + noise. `wrong_frac` of the sightings are replaced by a wrong
    blob: a random other floor pixel, still marked confident (a person the detector took for the robot).
    """
    rng = np.random.default_rng(seed)
    cams = [cam] if isinstance(cam, CameraSpec) else list(cam)
    poses_true = wander(n, dt_s, bounds=bounds, seed=seed)
    centres = poses_true[:, :2]
    views = []
    for c in cams:
        uv, ok = contact_pixels(c, poses_true, footprint or Footprint())
        uv = uv + rng.normal(0, pixel_sigma, uv.shape)
        wrong = rng.random(n) < wrong_frac
        other = np.column_stack(
            [rng.uniform(0, c.width - 1, n), rng.uniform(c.height * 0.3, c.height - 1, n)]
        )
        uv[wrong] = other[wrong]
        views.append((c, np.clip(uv, 0, [c.width - 1, c.height - 1]), ok))
    poses = centres + rng.normal(0, pose_sigma_m, centres.shape)
    rng_theta = rng.normal(0, 0.02 if pose_sigma_m > 0 else 0.0, n)
    cov = (pose_sigma_m**2, 0.0, 0.0, 0.0, pose_sigma_m**2, 0.0, 0.0, 0.0, 0.01)
    msgs: list[Message] = []
    for i in range(n):
        stamp = t0_ns + int(round(i * dt_s * 1e9))
        msgs.append(
            PoseEstimate(
                stamp_ns=stamp,
                robot_id=robot_id,
                map_id="synthetic",
                x_m=float(poses[i, 0]),
                y_m=float(poses[i, 1]),
                theta_rad=float(poses_true[i, 2] + rng_theta[i]),
                covariance=cov,
                converged=True,
                confidence=0.9,
                n_particles=500,
            )
        )
        for c, uv, ok in views:
            if not ok[i]:
                continue
            msgs.append(
                Detections(
                    stamp_ns=stamp,
                    cam_id=c.id,
                    frame_seq=i,
                    width=c.width,
                    height=c.height,
                    model_state="ready",
                    foreground_frac=0.01,
                    robot=RobotSighting(
                        track_id=1,
                        robot_id=robot_id,
                        contact=(float(uv[i, 0]), float(uv[i, 1])),
                        confidence=0.9,
                        confident=True,
                    ),
                )
            )
    return msgs, poses_true
