"""The camera model of a `CameraSpec`: OpenCV's pinhole with k1 k2 p1 p2 k3 distortion at a 6-DoF pose.

Forward: `project` (cv2.projectPoints, NaN outside the image or the lens' valid field). Inverse: `rays`, the
unit world-frame viewing ray of pixel coordinates, by inverting the distortion (a coarse
cv2.undistortPoints grid, interpolated, then refined on the exact model and checked by re-distorting).
"""

from __future__ import annotations

import math

import cv2
import numpy as np

from sim.world import CameraSpec


def valid_radius(dist: np.ndarray) -> float:
    """The largest undistorted normalized radius where the radial distortion is still monotonic."""
    k1, k2, _, _, k3 = dist
    r = np.linspace(0.0, 6.0, 60001)
    slope = 1 + 3 * k1 * r**2 + 5 * k2 * r**4 + 7 * k3 * r**6
    bad = np.nonzero(slope <= 0.05)[0]
    return float(r[bad[0]] * 0.98) if len(bad) else 6.0


def distort(xn: np.ndarray, yn: np.ndarray, dist: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """OpenCV's distortion of normalized coordinates."""
    k1, k2, p1, p2, k3 = dist
    r2 = xn * xn + yn * yn
    radial = 1 + r2 * (k1 + r2 * (k2 + r2 * k3))
    xd = xn * radial + 2 * p1 * xn * yn + p2 * (r2 + 2 * xn * xn)
    yd = yn * radial + p1 * (r2 + 2 * yn * yn) + 2 * p2 * xn * yn
    return xd, yd


def sample(img: np.ndarray, mx: np.ndarray, my: np.ndarray, border: int) -> np.ndarray:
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


class Lens:
    """Intrinsics, distortion and pose of one camera, with the maps between pixels and the world."""

    def __init__(self, spec: CameraSpec) -> None:
        self.width, self.height = spec.width, spec.height
        self.K = spec.camera_matrix()
        self.dist = np.asarray(spec.distortion, dtype=np.float64)
        self.R, self.t = spec.world_to_camera()
        self.rvec = cv2.Rodrigues(self.R)[0]
        self.eye = np.asarray(spec.position_m, dtype=np.float64)
        self.eye_xyz = tuple(float(c) for c in self.eye)  # Python floats keep float32 maths float32
        self.r_valid = valid_radius(self.dist)

    def undistort(self, u: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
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
        guess = sample(coarse, mu, mv, cv2.BORDER_REPLICATE).astype(np.float64)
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

    def rays(self, u: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Unit world-frame rays of pixel coordinates (arrays of one shape) and their validity."""
        xn, yn = self.undistort(u, v)
        xd, yd = distort(xn, yn, self.dist)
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

    def pixel_bbox(self, pts: np.ndarray, pad: int = 2) -> tuple[int, int, int, int] | None:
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
