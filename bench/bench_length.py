"""Is the default pipeline's cost linear in video length? (issue 31: a 4x longer 720p clip at most 4.4x)

    .venv/bin/python bench/bench_length.py [--frames 60] [--times 4] [--size 1280x720] [--repeat 1]

A synthetic static-camera clip (``traceforge.synthetic``: a box that moves twice, still between) is
rendered once and written as an H.264 mp4, once as it is and once repeated ``--times`` times back
to back (the same content, so only the length differs: each repeat starts with the box back at its
first pose, which the event chunker sees as one more event). Both go through the default
``traceforge process`` in a child, as ``bench/bench_pipeline.py`` runs a clip (same figures: wall,
stage table, peak RSS, decode in this process), and the ratios of the long clip to the short one
are printed: wall, tracking stage, decode, peak RSS. Linear is ``--times``; the issue's bound is
1.1 times that. Measured (2-core machine under load, 1280x720, 150 against 600 frames): wall 11.9
against 38.8 s (3.27x), tracking 3.74x, 2 against 8 chunks, peak RSS 500 against 528 MB (1.06x).
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_pipeline import bench_clip, report  # noqa: E402  (a bench script beside this one)

from traceforge.synthetic.render import render  # noqa: E402
from traceforge.synthetic.scene import SceneSpec  # noqa: E402
from traceforge.synthetic.writers import write_video  # noqa: E402


def clip_frames(n: int, width: int, height: int) -> np.ndarray:
    """(n, H, W, 3) frames: a static camera, the box moving over the second and fourth fifths."""
    a, b = n // 5, 2 * n // 5
    c, d = 3 * n // 5, 4 * n // 5
    spec = SceneSpec(width=width, height=height, n_frames=n, camera="static", object_motion=[(a, b), (c, d)],
                     seed=3)
    return render(spec).rgb


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=60, help="frames of the short clip")
    ap.add_argument("--times", type=int, default=4, help="how many times longer the long clip is")
    ap.add_argument("--size", default="1280x720", help="WxH (even)")
    ap.add_argument("--repeat", type=int, default=1, help="runs per clip (best of)")
    ap.add_argument("--set", dest="sets", action="append", default=[], metavar="KEY=VALUE",
                    help="config override for both runs (traceforge process --set)")
    args = ap.parse_args(argv)
    W, H = (int(x) for x in args.size.lower().split("x"))
    rgb = clip_frames(args.frames, W, H)
    with tempfile.TemporaryDirectory(prefix="tf-bench-length-") as d:
        tmp = Path(d)
        short = write_video(tmp / "short.mp4", rgb, 30.0)
        long_ = write_video(tmp / "long.mp4", np.concatenate([rgb] * args.times), 30.0)
        del rgb
        a = bench_clip(short, tmp, args.sets, args.repeat)
        report(a)
        b = bench_clip(long_, tmp, args.sets, args.repeat)
        report(b)
    k = args.times
    print(f"{k}x longer ({b['frames']} against {a['frames']} frames): wall {b['wall_s'] / a['wall_s']:.2f}x, "
          f"track {b['stages_s']['track'] / max(a['stages_s']['track'], 1e-9):.2f}x, "
          f"decode {b['decode_s'] / a['decode_s']:.2f}x, chunks {b['n_chunks']} against {a['n_chunks']}, "
          f"peak RSS {b['peak_rss_mb'] / a['peak_rss_mb']:.2f}x (linear: {k}x, bound {1.1 * k:.1f}x)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
