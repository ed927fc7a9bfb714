#!/usr/bin/env python3
"""Render the README's picture, ``docs/figures/preview.png``.

A synthetic tabletop (``traceforge.synthetic``: orbiting camera, a box that moves) is written as a TUM
RGB-D folder and run through the pipeline with previews on, exactly as ``traceforge process --previews``
would. The picture is the chunk's track overlay (a late frame of ``<key>.preview.mp4``: each grid point
with its recent track, coloured by depth) beside its ``<key>.trace3d.png`` (the retimed 3D trace in the
reference camera).

    .venv/bin/python scripts/make_readme_figure.py [--out docs/figures/preview.png]

Deterministic up to the encoders; takes a few seconds on a CPU.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

import cv2
import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

MAX_BYTES = 300_000


def _last_frames(mp4: Path, frac: float) -> np.ndarray:
    """The frame at ``frac`` of the way through an mp4, RGB."""
    import av

    with av.open(str(mp4)) as f:
        frames = [fr.to_ndarray(format="rgb24") for fr in f.decode(video=0)]
    return frames[min(len(frames) - 1, int(round(frac * (len(frames) - 1))))]


def _label(img: np.ndarray, text: str) -> np.ndarray:
    out = img.copy()
    cv2.rectangle(out, (0, 0), (out.shape[1], 24), (255, 255, 255), -1)
    cv2.putText(out, text, (8, 17), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (30, 30, 30), 1, cv2.LINE_AA)
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", type=Path, default=REPO / "docs" / "figures" / "preview.png")
    args = ap.parse_args(argv)

    from traceforge.config import Config
    from traceforge.pipeline import process_input
    from traceforge.synthetic.render import SceneSpec, render
    from traceforge.synthetic.writers import write_tum

    seq = render(SceneSpec(width=320, height=240, n_frames=40, camera="orbit", object_motion=[(6, 34)], seed=0))
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        rec = write_tum(tmp / "tabletop", seq.rgb, seq.depth, seq.K, seq.fps, seq.cam_from_world)
        cfg = Config()
        cfg.output.previews = True
        manifest = process_input(rec, tmp / "out", "tabletop", cfg)
        if manifest["status"] != "done" or not manifest["chunks"]:
            print(f"no chunk to draw: {manifest.get('reason')}", file=sys.stderr)
            return 1
        chunk = next((c for c in manifest["chunks"] if c["mode"] == "3d"), manifest["chunks"][0])
        folder = tmp / "out" / "tabletop"
        key = chunk["triplets"][0]  # a chunk's previews are fields of its first triplet
        overlay = _last_frames(folder / f"{key}.preview.mp4", 0.85)
        trace3d = cv2.cvtColor(cv2.imread(str(folder / f"{key}.trace3d.png")), cv2.COLOR_BGR2RGB)

    h = overlay.shape[0]
    trace3d = cv2.resize(trace3d, (round(trace3d.shape[1] * h / trace3d.shape[0]), h), interpolation=cv2.INTER_AREA)
    gap = np.full((h, 8, 3), 255, np.uint8)
    pic = np.hstack([_label(overlay, f"tracks, {chunk['mode'].upper()} chunk, colour = depth"), gap,
                     _label(trace3d, "retimed trace, reference camera")])
    args.out.parent.mkdir(parents=True, exist_ok=True)
    ok, png = cv2.imencode(".png", cv2.cvtColor(pic, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_PNG_COMPRESSION, 9])
    assert ok
    if png.nbytes > MAX_BYTES:  # keep the repository small: fall back to a smaller picture
        pic = cv2.resize(pic, (pic.shape[1] * 3 // 4, pic.shape[0] * 3 // 4), interpolation=cv2.INTER_AREA)
        ok, png = cv2.imencode(".png", cv2.cvtColor(pic, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_PNG_COMPRESSION, 9])
    args.out.write_bytes(png.tobytes())
    print(f"wrote {args.out} ({pic.shape[1]}x{pic.shape[0]}, {png.nbytes // 1024} KB) from triplet {key} "
          f"({chunk['mode']})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
