"""`process --engine ray` on a two-node Ray cluster against `--jobs 2`, s3:// to s3://, same inputs (issue 34).

    sudo .venv/bin/python bench/bench_ray.py [--inputs 200] [--frames 8] [--size 160x120] [--repeat 1]
                                             [--json figures.json]

Starts, as tests/test_ray.py does (tests/raycluster.py), a head and a second raylet with one CPU each
and moto's S3 server in a network namespace with only `lo` up (needs root for `ip netns`), puts
``--inputs`` small synthetic videos (eight scenes, ``--frames`` frames each) in a bucket, then runs in
that namespace, in this order:

* ``traceforge process s3://tfbench/in/ --out s3://tfbench/jobs2/ --jobs 2`` (two processes);
* ``traceforge process s3://tfbench/in/ --out s3://tfbench/ray/ --engine ray --address ...``
  (one task per input, at most one running on each node: two at a time, as ``--jobs 2``).

Each wall time is the whole command's, start-up included (Python, connecting to the cluster). It
prints both walls, the overhead ratio ray / jobs2 (target at most 1.15) and whether every input was
done and both outputs are the same (bar manifests' timings). With ``--repeat N`` the two runs
alternate N times, each into a fresh prefix, and the ratio is of the medians. Timings on a shared
machine are noisy: the load average is printed beside them.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

from raycluster import cluster, differences  # noqa: E402

from traceforge.synthetic.render import SceneSpec, render  # noqa: E402
from traceforge.synthetic.writers import write_video  # noqa: E402

OPTS = ("--chunking", "fixed")
TARGET = 1.15


def make_inputs(d: Path, n: int, frames: int, width: int, height: int) -> None:
    seqs = [render(SceneSpec(width=width, height=height, n_frames=frames, camera="orbit",
                             object_motion=[(1, frames - 1)], seed=s)) for s in range(8)]
    for i in range(n):
        seq = seqs[i % len(seqs)]
        write_video(d / f"v{i:04d}.mp4", seq.rgb, seq.fps)


def timed(c, *args: str) -> tuple[float, str]:
    t0 = time.perf_counter()
    r = c.run(*args, timeout=3600)
    wall = time.perf_counter() - t0
    if r.returncode != 0:
        raise SystemExit(f"traceforge {' '.join(args)} failed ({r.returncode}):\n{r.stdout[-3000:]}{r.stderr[-3000:]}")
    return wall, r.stdout.strip().splitlines()[-1]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--inputs", type=int, default=200)
    ap.add_argument("--frames", type=int, default=8)
    ap.add_argument("--size", default="160x120")
    ap.add_argument("--repeat", type=int, default=1)
    ap.add_argument("--json", type=Path)
    args = ap.parse_args(argv)
    width, height = map(int, args.size.split("x"))
    with tempfile.TemporaryDirectory(prefix="bench-ray-") as tmp:
        tmp = Path(tmp)
        (tmp / "in").mkdir()
        make_inputs(tmp / "in", args.inputs, args.frames, width, height)
        (tmp / "cluster").mkdir()
        with cluster(tmp / "cluster") as c:
            if c is None:
                raise SystemExit("needs root for `ip netns` (Ray must run where only lo is up)")
            c.s3fs(f"fs.mkdir('tfbench'); fs.put({str(tmp / 'in')!r} + '/', 'tfbench/in/', recursive=True)")
            walls: dict[str, list[float]] = {"jobs2": [], "ray": []}
            for i in range(args.repeat):
                for name, extra in (("jobs2", ("--jobs", "2")), ("ray", ("--engine", "ray", "--address", c.address))):
                    wall, summary = timed(c, "process", "s3://tfbench/in/", "--out", f"s3://tfbench/{name}{i}/",
                                          *OPTS, *extra)
                    walls[name].append(wall)
                    print(f"{name:6s} run {i + 1}: {wall:7.1f} s  ({summary}; load average "
                          f"{os.getloadavg()[0]:.1f})", flush=True)
                    if f"{args.inputs} of {args.inputs} inputs complete" not in summary:
                        raise SystemExit(f"{name}: not every input was done: {summary}")
            c.s3fs(f"fs.get('tfbench/jobs20/', {str(tmp / 'jobs2')!r} + '/', recursive=True); "
                   f"fs.get('tfbench/ray0/', {str(tmp / 'ray')!r} + '/', recursive=True)", timeout=600)
            diffs = differences(tmp / "ray", tmp / "jobs2", "s3://tfbench/in/", "s3://tfbench/in/")
            busy = {name: sum(json.loads(m.read_text())["wall_s"] for m in (tmp / name).glob("*/manifest.json"))
                    for name in ("jobs2", "ray")}
    jobs2, ray = statistics.median(walls["jobs2"]), statistics.median(walls["ray"])
    ratio = ray / jobs2
    print(f"{args.inputs} inputs ({args.frames} frames, {args.size}), s3:// to s3://, two nodes of one CPU each")
    print(f"--jobs 2:      {jobs2:7.1f} s")
    print(f"--engine ray:  {ray:7.1f} s")
    print(f"inputs' own seconds (manifests' wall_s, summed; first run): --jobs 2 {busy['jobs2']:.1f} s, "
          f"ray {busy['ray']:.1f} s")
    print(f"overhead ratio ray / jobs2: {ratio:.3f} (target <= {TARGET}: {'met' if ratio <= TARGET else 'NOT met'})")
    print(f"outputs the same (timings aside): {'yes' if not diffs else 'NO: ' + ', '.join(diffs[:10])}")
    if args.json:
        args.json.write_text(json.dumps({"inputs": args.inputs, "frames": args.frames, "size": args.size,
                                         "walls": walls, "jobs2_s": jobs2, "ray_s": ray, "ratio": ratio, "input_seconds": busy,
                                         "same_outputs": not diffs}, indent=2))
    return 0 if not diffs else 1


if __name__ == "__main__":
    sys.exit(main())
