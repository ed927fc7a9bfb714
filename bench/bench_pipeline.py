"""The default pipeline end to end on real clips, as a ratio of decoding them (issue 31).

    .venv/bin/python bench/bench_pipeline.py [--clips 03_blocks.mp4 pstudio.mp4] [--repeat 3]
                                             [--set events.pair_fps=0 ...] [--json figures.json]

Each clip (``03_blocks.mp4``, ``pstudio.mp4``, ``apple.mp4``, ``redkitchen_tum`` in
../shared/data/real; ``--data`` another folder; a clip that is absent is skipped with a message) is
run through ``traceforge process CLIP --out DIR`` in a child process, as a new user runs it (default
config, plus any ``--set`` passed through, so a setting's before and after can be compared).
Beside it, in this process, the same clip is decoded with the pipeline's own reader
(``open_source(...).frames()``, every frame, nothing else). Per clip it prints:

* video seconds (frames decoded / fps), wall seconds of the whole ``process`` command (start-up
  included), the real-time factor (video s / wall s) and the ratio to decoding (wall / decode);
* the stage table (the manifest's ``timings_s``: events, decode, track, camera, lift, instructions,
  write) and the events stage's own real-time factor;
* chunks, triplets (3D) and the chunk frame ranges;
* the peak RSS of that ``process`` child alone (its own ``VmHWM``, read as it exits).

With ``--repeat N`` the times are the best of N runs (the wall time's median is shown too) and the
peak RSS the largest.
``--json FILE`` saves the figures. Timings on a shared machine are noisy: compare settings in one run.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from traceforge.io import open_source

DATA = Path(__file__).resolve().parents[1] / ".." / "shared" / "data" / "real"
CLIPS = ("03_blocks.mp4", "pstudio.mp4", "apple.mp4", "redkitchen_tum")
STAGES = ("events", "decode", "track", "camera", "lift", "instructions", "write")


def decode(path: Path) -> tuple[float, int, float]:
    """Wall seconds to decode every frame with the pipeline's reader, frames, fps."""
    t0 = time.perf_counter()
    src = open_source(path)
    try:
        n = sum(1 for _ in src.frames())
        return time.perf_counter() - t0, n, float(src.info.fps)
    finally:
        src.close()


# The child's own peak, written as it exits: the kernel's ru_maxrss (wait4, getrusage) carries the
# parent's resident size at fork across exec (a 2.4 GB test process made a tiny clip read 2.4 GB),
# while /proc/self/status's VmHWM belongs to the address space the exec made.
_CHILD = """import atexit, os, runpy, sys
def _peak():
    with open(os.environ["TRACEFORGE_BENCH_PEAK"], "w") as f:
        f.write(next(line.split()[1] for line in open("/proc/self/status") if line.startswith("VmHWM")))
atexit.register(_peak)
sys.argv = ["traceforge"] + sys.argv[1:]
runpy.run_module("traceforge", run_name="__main__")
"""


def process(path: Path, out: Path, sets: list[str]) -> tuple[float, int, dict]:
    """One ``traceforge process`` child: wall seconds, its peak RSS in bytes, the manifest."""
    out = out.resolve()
    cmd = [sys.executable, "-c", _CHILD, "process", str(path.resolve()), "--out", str(out)]
    for s in sets:
        cmd += ["--set", s]
    log, peak = out.with_suffix(".log"), out.with_suffix(".peak")
    t0 = time.perf_counter()
    with open(log, "w") as f:
        # cwd: the run's own folder. ``python -c`` puts the working directory first on sys.path, so
        # from a checkout the child imported that checkout's traceforge whatever PYTHONPATH named
        # (a baseline run from a worktree of an older commit ran today's code).
        child = subprocess.run(cmd, stdout=f, stderr=subprocess.STDOUT, cwd=out.parent,
                               env=dict(os.environ, TRACEFORGE_BENCH_PEAK=str(peak)))
    wall = time.perf_counter() - t0
    if child.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)} exited {child.returncode}:\n{log.read_text()[-2000:]}")
    manifests = list(out.glob("*/manifest.json"))
    if len(manifests) != 1:
        raise RuntimeError(f"expected one manifest under {out}, found {len(manifests)}")
    return wall, int(peak.read_text()) * 1024, json.loads(manifests[0].read_text())  # VmHWM: kB


def bench_clip(path: Path, tmp: Path, sets: list[str], repeat: int) -> dict:
    """The figures of one clip, best of ``repeat`` runs (decode and process interleaved)."""
    decs, walls, rss, best = [], [], [], None
    for i in range(repeat):
        dec, n, fps = decode(path)
        decs.append(dec)
        wall, peak, m = process(path, tmp / f"{path.stem}-{i}", sets)
        walls.append(wall)
        rss.append(peak)
        if best is None or wall < best[0]:
            best = (wall, m)
    wall, m = best
    video_s = n / fps
    dec = min(decs)
    stages = {k: m["timings_s"].get(k, 0.0) for k in STAGES}
    return {
        "clip": path.name, "frames": n, "fps": round(fps, 3), "video_s": round(video_s, 3),
        "size": m["image_size"], "decode_s": round(dec, 3), "wall_s": round(wall, 3),
        "wall_median_s": round(statistics.median(walls), 3), "realtime_x": round(video_s / wall, 3),
        "decode_ratio": round(wall / dec, 2), "stages_s": stages,
        "events_realtime_x": round(video_s / stages["events"], 2) if stages["events"] > 0 else None,
        "chunking": m["chunking"].get("method"), "n_chunks": m["n_chunks"], "n_triplets": m["n_triplets"],
        "n_3d": m["n_3d"], "chunks": [c["frames"] for c in m["chunks"]], "peak_rss_mb": round(max(rss) / 2**20, 1),
    }


def report(r: dict) -> None:
    W, H = r["size"]
    print(f"{r['clip']} ({W}x{H}, {r['frames']} frames at {r['fps']:g} fps, {r['video_s']:.1f} s of video)")
    print(f"  wall {r['wall_s']:.2f} s (median {r['wall_median_s']:.2f}), real-time factor {r['realtime_x']:.3f}x, "
          f"decode {r['decode_s']:.2f} s, {r['decode_ratio']:.1f}x decoding, peak RSS {r['peak_rss_mb']:.0f} MB")
    ev = f" (events {r['events_realtime_x']:.1f}x real time)" if r["events_realtime_x"] else ""
    print("  stages: " + ", ".join(f"{k} {v:.2f}" for k, v in r["stages_s"].items()) + ev)
    print(f"  {r['chunking']}: {r['n_chunks']} chunks {r['chunks']}, {r['n_triplets']} triplets ({r['n_3d']} 3D)")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, default=DATA, help="folder of the clips")
    ap.add_argument("--clips", nargs="+", default=list(CLIPS))
    ap.add_argument("--repeat", type=int, default=1)
    ap.add_argument("--set", dest="sets", action="append", default=[], metavar="KEY=VALUE",
                    help="passed to process as --set (repeatable)")
    ap.add_argument("--json", type=Path, help="save the figures here")
    args = ap.parse_args(argv)
    results = []
    with tempfile.TemporaryDirectory() as tmp:
        for name in args.clips:
            path = args.data / name
            if not path.exists():
                print(f"{name}: skipped ({path} is absent)")
                continue
            results.append(bench_clip(path, Path(tmp), args.sets, max(1, args.repeat)))
            report(results[-1])
    if args.json:
        args.json.write_text(json.dumps({"sets": args.sets, "repeat": args.repeat, "clips": results}, indent=2))
    return 0 if results else 1


if __name__ == "__main__":
    sys.exit(main())
