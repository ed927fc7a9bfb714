"""A batch's throughput: ``traceforge process`` over a folder with ``--jobs 1`` against the default
(``--jobs 0``: one process a usable CPU, :func:`traceforge.batch.auto_jobs`), in the same run.

    .venv/bin/python bench/bench_jobs.py [--clips 03_blocks.mp4 pstudio.mp4] [--copies 2] [--repeat 1]

The clips (in ../shared/data/real, or ``--data``; absent ones are skipped) are copied ``--copies``
times into one input folder (copies, not links: a batch takes one path once). Printed: the video
seconds, each setting's wall seconds (best of ``--repeat``) and real-time factor, the ratio, and
whether the two runs wrote the same files (every file but the manifests, whose timings differ).

Measured on this 2-core machine (03_blocks.mp4 and pstudio.mp4, 2 copies each, 79.5 s of video),
``--repeat 2``: ``--jobs 1`` 69.6 s (1.14x real time), default (2 jobs) 41.7 s (1.90x), ratio 1.67,
same files; single runs 1.38-1.62.
"""

from __future__ import annotations

import argparse
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from traceforge.io import open_source

DATA = Path(__file__).resolve().parents[1] / ".." / "shared" / "data" / "real"


def video_seconds(path: Path) -> float:
    src = open_source(path)
    try:
        return src.info.n_frames / float(src.info.fps)
    finally:
        src.close()


def run(inputs: Path, out: Path, jobs: list[str]) -> float:
    t0 = time.perf_counter()
    r = subprocess.run([sys.executable, "-m", "traceforge", "process", str(inputs), "--out", str(out), *jobs],
                       capture_output=True, text=True)
    if r.returncode != 0:
        raise RuntimeError(f"traceforge process {' '.join(jobs)} exited {r.returncode}:\n{r.stderr[-2000:]}")
    return time.perf_counter() - t0


def same_files(a: Path, b: Path) -> bool:
    files = sorted(p.relative_to(a) for p in a.rglob("*") if p.is_file() and p.name != "manifest.json")
    other = sorted(p.relative_to(b) for p in b.rglob("*") if p.is_file() and p.name != "manifest.json")
    return files == other and all((a / f).read_bytes() == (b / f).read_bytes() for f in files)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, default=DATA)
    ap.add_argument("--clips", nargs="+", default=["03_blocks.mp4", "pstudio.mp4"])
    ap.add_argument("--copies", type=int, default=2)
    ap.add_argument("--repeat", type=int, default=1)
    args = ap.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        inputs, video_s = Path(tmp) / "in", 0.0
        inputs.mkdir()
        for name in args.clips:
            src = args.data / name
            if not src.exists():
                print(f"{src}: absent, skipped")
                continue
            for k in range(args.copies):
                dst = inputs / f"{src.stem}-{k}{src.suffix}"
                (shutil.copytree if src.is_dir() else shutil.copy)(src, dst)
                video_s += video_seconds(dst)
        if not any(inputs.iterdir()):
            print("no clip found")
            return 1
        walls = {}
        for label, jobs in (("--jobs 1", ["--jobs", "1"]), ("default", [])):
            walls[label] = min(run(inputs, Path(tmp) / f"out-{label[-1]}-{i}", jobs) for i in range(args.repeat))
            print(f"{label:9s} wall {walls[label]:6.1f} s, {video_s / walls[label]:.2f}x real time")
        same = same_files(Path(tmp) / "out-1-0", Path(tmp) / "out-t-0")
        print(f"{video_s:.1f} s of video; ratio {walls['--jobs 1'] / walls['default']:.2f}; same files: {same}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
