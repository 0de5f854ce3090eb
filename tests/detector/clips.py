"""The real camera clips, decoded once per test session."""

from __future__ import annotations

from functools import cache
from pathlib import Path

import cv2
import numpy as np
import pytest

DATA = Path(__file__).parents[2].parent / "shared" / "data"


@cache
def _read(name: str) -> tuple[np.ndarray, float]:
    cap = cv2.VideoCapture(str(DATA / name))
    fps = cap.get(cv2.CAP_PROP_FPS) or 25.0
    frames = []
    while True:
        ok, f = cap.read()
        if not ok:
            break
        frames.append(f)
    cap.release()
    return np.stack(frames), fps


def clip(name: str) -> tuple[np.ndarray, float]:
    """All frames (N, H, W, 3) of a clip and its frame rate; skips the test loudly if the clip is absent."""
    if not (DATA / name).is_file():
        pytest.skip(f"REAL CLIP MISSING: {DATA / name} not found; this acceptance test did not run")
    return _read(name)
