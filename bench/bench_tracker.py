"""Tracker speed: ms per frame for a 20x20 grid (400 points) at 640x480 and 1280x720, on one core,
as a ratio of pure decoding of the same frames in the same process.

    .venv/bin/python bench/bench_tracker.py [--tracker flowlk] [--frames 48] [--repeat 2]

The frames are the real TUM fr1_rpy clip (fast hand-held rotation; ../shared/data/real/tum_fr1_rpy)
resized to each size, else a synthetic orbit rendered here. Decoding is the same frames written
as an H.264 mp4 and decoded back with the project's reader. Each repeat tracks a fresh clip (no
cached flow). OpenCV runs single-threaded (``cv2.setNumThreads(1)``). Target: flowlk <= 12 ms per
frame at 640x480. The same clip with 25 points shows the part of the cost that does not grow with
the points (flow, the alignment calls' set-up, re-anchoring).
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

from traceforge import geometry as geo
from traceforge.config import Config
from traceforge.io import open_source
from traceforge.registry import TRACKERS
from traceforge.synthetic.writers import write_video
from traceforge.types import Chunk, Clip

REPO = Path(__file__).resolve().parents[1]
SIZES = ((640, 480), (1280, 720))


def source_frames(n: int) -> tuple[np.ndarray, str]:
    """The first ``n`` frames of fr1_rpy, else of a synthetic orbit, and which of the two they are:
    the figures of the two are not comparable, so the run says which it timed."""
    real = REPO.parent / "shared" / "data" / "real" / "tum_fr1_rpy"
    if real.is_dir():
        src = open_source(real)
        frames = [f.rgb for _, f in zip(range(n), src.frames())]
        src.close()
        return np.stack(frames), f"TUM fr1_rpy ({real})"
    from traceforge.synthetic.render import SceneSpec, render

    return (render(SceneSpec(width=640, height=480, n_frames=n, camera="orbit")).rgb,
            f"a synthetic orbit ({real} is absent)")


def decode_ms(path: Path) -> float:
    t0 = time.perf_counter()
    src = open_source(path)
    n = sum(1 for _ in src.frames())
    src.close()
    return 1000 * (time.perf_counter() - t0) / n


def track_ms(name: str, frames: np.ndarray, grid: int = 20) -> float:
    T, H, W = frames.shape[:3]
    clip = Clip(chunk=Chunk(0, 0, T), frames=frames, depth=None, indices=np.arange(T), fps=30.0)
    tracker = TRACKERS.create(name, Config())
    t0 = time.perf_counter()
    tracker.track(clip, geo.grid_points(W, H, grid))
    return 1000 * (time.perf_counter() - t0) / T


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--tracker", default="flowlk")
    ap.add_argument("--frames", type=int, default=48)
    ap.add_argument("--repeat", type=int, default=2)
    args = ap.parse_args()
    cv2.setNumThreads(1)
    base, what = source_frames(args.frames)
    print(f"frames: {what}")
    with tempfile.TemporaryDirectory() as tmp:
        for W, H in SIZES:
            frames = np.stack([cv2.resize(f, (W, H), interpolation=cv2.INTER_LINEAR) for f in base])
            path = write_video(Path(tmp) / f"bench_{W}x{H}.mp4", frames, 30.0)
            dec = min(decode_ms(path) for _ in range(args.repeat))
            trk = min(track_ms(args.tracker, frames) for _ in range(args.repeat))
            few = min(track_ms(args.tracker, frames, 5) for _ in range(args.repeat))
            print(f"{W}x{H}: decode {dec:6.2f} ms/frame, {args.tracker} {trk:6.2f} ms/frame "
                  f"({trk / dec:.2f}x decoding), 400 points, {args.frames} frames, 1 thread; "
                  f"with 25 points {few:6.2f} ms/frame (the per-frame part)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
