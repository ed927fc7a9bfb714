"""Triplets per second at query stride 0 and 5, RGB-D and RGB-only COLMAP, in one process.

    .venv/bin/python bench/bench_triplets.py [--strides 0 5] [--repeat 1] [--frames 240]

RGB-D: bench_sensor.py's input (the real 7-Scenes clip in ../shared/data/real/redkitchen_tum, else a
synthetic 640x480 scene), fixed chunks. RGB only: bench_colmap.py's 8 s 640x480 30 fps orbit, pose =
colmap, one chunk. Per run: wall time, triplets, triplets per second, per-stage seconds; then the
ratio of stride 5's time to stride 0's on RGB-D (target <= 2x) and COLMAP's real-time factor at
stride 5 (clip seconds / wall seconds, target >= 1x).
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from bench_colmap import scene as colmap_scene  # noqa: E402
from bench_sensor import default_input  # noqa: E402

from traceforge.config import Config  # noqa: E402
from traceforge.pipeline import process_input  # noqa: E402


def run(path: Path, out: Path, cfg: Config, repeat: int) -> tuple[float, dict]:
    """Best wall time of ``repeat`` runs and that run's manifest."""
    best, manifest = float("inf"), {}
    for i in range(repeat):
        t0 = time.perf_counter()
        m = process_input(path, out / f"r{i}", "bench", cfg)
        dt = time.perf_counter() - t0
        if dt < best:
            best, manifest = dt, m
    return best, manifest


def report(name: str, stride: int, dt: float, m: dict) -> None:
    n = m["n_triplets"]
    stages = ", ".join(f"{k} {v:.2f}" for k, v in sorted(m["timings_s"].items(), key=lambda kv: -kv[1]))
    print(f"{name:7s} stride {stride}: {dt:7.2f} s, {m['n_chunks']} chunks, {n} triplets ({m['n_3d']} 3D), "
          f"{n / dt:6.2f} triplets/s; stages: {stages}")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--strides", type=int, nargs="+", default=[0, 5])
    ap.add_argument("--repeat", type=int, default=1)
    ap.add_argument("--frames", type=int, default=240, help="frames of the COLMAP orbit clip (30 fps)")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        rgbd = default_input(tmp)
        rgb, _, _, fps, video = colmap_scene(args.frames)
        times: dict[tuple[str, int], float] = {}
        for stride in args.strides:
            cfg = Config()
            cfg.chunk.method = "fixed"
            cfg.chunk.query_stride = stride
            dt, m = run(rgbd, tmp / f"rgbd{stride}", cfg, args.repeat)
            times["rgbd", stride] = dt
            report("RGB-D", stride, dt, m)
        for stride in args.strides:
            cfg = Config()
            cfg.pose = "colmap"
            cfg.chunk.method = "fixed"
            cfg.chunk.window = 100000  # one chunk, as bench_colmap.py
            cfg.chunk.query_stride = stride
            dt, m = run(video, tmp / f"colmap{stride}", cfg, args.repeat)
            times["colmap", stride] = dt
            report("COLMAP", stride, dt, m)
            print(f"        real-time factor ({len(rgb) / fps:.1f} s clip): {len(rgb) / fps / dt:.2f}x (target >= 1x)")
        if ("rgbd", 0) in times and ("rgbd", 5) in times:
            print(f"RGB-D stride 5 / stride 0 time: {times['rgbd', 5] / times['rgbd', 0]:.2f}x (target <= 2x)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
