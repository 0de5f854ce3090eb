"""`intercept bench detector`: the per-frame pipeline against OpenCV's MOG2 on the same frames, one core.

Frames: 640x480 colour, a textured static scene with sensor noise, global flicker (+-4 %), two moving
objects and a cast shadow; generated once, before timing. `pipeline_ms_median` times W4 normalization +
classification (+ shadows) + slow update + median filter + closing + connected components + blob features
(BlobExtractor.extract) per frame after training; `mog2_ms_median` times
`cv2.createBackgroundSubtractorMOG2().apply` on the same frames (after the same number of warm-up frames).
Both with cv2.setNumThreads(1), timed alternately frame by frame. The headline figures are the calling
thread's CPU time (one core, immune to other processes taking the CPU away); wall-clock figures alongside.
"""

from __future__ import annotations

import json
import statistics
import sys
import time

import cv2
import numpy as np

from services.detector.background import W4Background, W4Params
from services.detector.blobs import BlobExtractor
from services.runtime.errors import CommandParser, positive_int

W, H = 640, 480


def make_frames(n: int, seed: int = 0) -> list[np.ndarray]:
    """n synthetic 640x480 BGR frames (see the module docstring)."""
    rng = np.random.default_rng(seed)
    base = cv2.GaussianBlur(rng.integers(0, 255, (H, W, 3), dtype=np.uint8), (0, 0), 2.0)
    base = cv2.normalize(base, None, 50, 210, cv2.NORM_MINMAX).astype(np.float32)
    noise = [rng.normal(0, 2.0, (H, W, 3)).astype(np.float32) for _ in range(4)]
    frames = []
    for i in range(n):
        g = 1.0 + 0.04 * float(np.sin(i * 0.9))
        f = base * g + noise[i % 4]
        x = 60 + (i * 4) % 480
        shadow = np.zeros((H, W), np.uint8)
        cv2.ellipse(shadow, (x + 60, 330), (60, 14), 0, 0, 360, 255, -1)
        f[shadow > 0] *= 0.6
        cv2.rectangle(f, (x, 220), (x + 70, 320), (40, 40, 200), -1)
        cv2.circle(f, (560 - (i * 3) % 400, 140), 28, (200, 120, 60), -1)
        frames.append(np.clip(f, 0, 255).astype(np.uint8))
    return frames


def _time_interleaved(fns, frames: list[np.ndarray], reps: int) -> list[tuple[list[float], list[float]]]:  # noqa: ANN001
    """(thread CPU ms, wall ms) per call of each fn, alternating on every frame so that load from other
    processes hits both alike."""
    out: list[tuple[list[float], list[float]]] = [([], []) for _ in fns]
    for r in range(reps):
        for i, f in enumerate(frames):
            for k, fn in enumerate(fns):
                c0, t0 = time.thread_time_ns(), time.perf_counter_ns()
                fn(f, i + r * len(frames))
                out[k][0].append((time.thread_time_ns() - c0) / 1e6)
                out[k][1].append((time.perf_counter_ns() - t0) / 1e6)
    return out


def run(n_frames: int = 60, reps: int = 3, train_frames: int = 30) -> dict[str, object]:
    """Time both; returns the figures."""
    cv2.setNumThreads(1)
    frames = make_frames(n_frames + train_frames)
    train, test = frames[:train_frames], frames[train_frames:]
    fps = 30.0
    bg = W4Background(W4Params(train_s=(train_frames - 2) / fps))
    ex = BlobExtractor()
    for i, f in enumerate(train):
        bg.apply(f, int(i * 1e9 / fps))
    assert bg.ready, "the W4 model did not finish training"

    def ours(f: np.ndarray, i: int) -> None:
        mask = bg.apply(f, int((train_frames + i) * 1e9 / fps))
        ex.extract(ex.clean(mask))

    mog = cv2.createBackgroundSubtractorMOG2()
    for f in train:
        mog.apply(f)
    (ours_cpu, ours_wall), (mog_cpu, mog_wall) = _time_interleaved(
        (ours, lambda f, _i: mog.apply(f)), test, reps
    )
    p, m = statistics.median(ours_cpu), statistics.median(mog_cpu)
    return {
        "pipeline_ms_median": round(p, 3),
        "mog2_ms_median": round(m, 3),
        "speedup_vs_mog2": round(m / p, 2),
        "pipeline_ms_p95": round(float(np.percentile(ours_cpu, 95)), 3),
        "pipeline_wall_ms_median": round(statistics.median(ours_wall), 3),
        "pipeline_wall_ms_min": round(min(ours_wall), 3),
        "mog2_wall_ms_median": round(statistics.median(mog_wall), 3),
        "mog2_wall_ms_min": round(min(mog_wall), 3),
        "clock": "thread CPU time (time.thread_time_ns); wall figures alongside",
        "frames": len(ours_cpu),
        "frame": f"{W}x{H} bgr8",
        "threads": 1,
        "peer": f"OpenCV {cv2.__version__} createBackgroundSubtractorMOG2 (default parameters)",
    }


def main(argv: list[str] | None = None) -> int:
    """Print the bench figures (one JSON object with --json)."""
    ap = CommandParser(prog="intercept bench detector", description=__doc__.split("\n\n")[0])
    ap.add_argument("--json", action="store_true", help="print exactly one JSON object")
    ap.add_argument("--frames", type=positive_int, default=60)
    ap.add_argument("--reps", type=positive_int, default=3)
    ap.add_argument(
        "--train-frames", type=positive_int, default=30, help="frames the W4 model trains on first"
    )
    args = ap.parse_args(argv)
    out = run(args.frames, args.reps, args.train_frames)
    print(json.dumps(out) if args.json else "\n".join(f"{k}: {v}" for k, v in out.items()))
    return 0


if __name__ == "__main__":
    sys.exit(main())
