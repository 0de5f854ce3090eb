"""Ghosts: foreground left where something stood while the background was learned, and has since moved on.

A robot standing in view while the detector (re)trains is learned into the background; when it drives off,
its old place differs from the model and shows as a robot-sized blob that never moves. W4's absorption takes
it in only after `absorb_s` (60 s) — a minute in which the picker sees two robot-like blobs and is sure of
neither. The outline tells them apart at once: a real object's outline is an edge of the current frame (the
object against the floor); a ghost's outline is an edge of the background reference (the robot that stood
there) and not of the frame (the floor it left). A blob whose outline is an edge in the frame at less than
`edge_ratio` of its strength in the reference is taken into the background at once.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np


@dataclass(frozen=True)
class GhostParams:
    """Ghost test thresholds (edge strengths are mean |Sobel x| + |Sobel y| of grey levels, 3x3)."""

    enabled: bool = True
    edge_ratio: float = 0.5
    """a blob is a ghost when its outline's edge strength in the frame is below this share of the reference's"""
    min_reference_edge: float = 40.0
    """an outline weaker than this in the reference carries no evidence either way (a lighting change)"""
    band_px: int = 2
    """the outline: pixels within this distance of the blob's boundary, on both sides"""


def _grey(image: np.ndarray) -> np.ndarray:
    img = image if image.dtype == np.uint8 else cv2.convertScaleAbs(image)
    return cv2.cvtColor(img, cv2.COLOR_BGR2GRAY) if img.ndim == 3 else img


def _edge_strength(grey: np.ndarray) -> np.ndarray:
    gx = cv2.Sobel(grey, cv2.CV_16S, 1, 0, ksize=3)
    gy = cv2.Sobel(grey, cv2.CV_16S, 0, 1, ksize=3)
    return cv2.add(cv2.convertScaleAbs(gx), cv2.convertScaleAbs(gy), dtype=cv2.CV_16U)


def outline_edges(
    frame: np.ndarray, reference: np.ndarray, region: np.ndarray, band_px: int = 2
) -> tuple[float, float]:
    """(edge strength along the region's outline in the frame, in the reference): all three cut to the
    same window, `region` a uint8/bool mask of the blob's pixels. The window needs band_px + 1 px of
    margin round the region."""
    mask = region.astype(np.uint8)
    kernel = np.ones((2 * band_px + 1, 2 * band_px + 1), np.uint8)
    outline = cv2.subtract(cv2.dilate(mask, kernel), cv2.erode(mask, kernel))
    if not cv2.countNonZero(outline):
        return 0.0, 0.0
    in_frame = float(cv2.mean(_edge_strength(_grey(frame)), mask=outline)[0])
    in_reference = float(cv2.mean(_edge_strength(_grey(reference)), mask=outline)[0])
    return in_frame, in_reference


def is_ghost(in_frame: float, in_reference: float, p: GhostParams) -> bool:
    """The outline is an edge of the background, not of the frame."""
    return in_reference >= p.min_reference_edge and in_frame < p.edge_ratio * in_reference
