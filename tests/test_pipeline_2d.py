"""RGB-only inputs without depth: honest 2D chunks with correct image-space traces."""

from __future__ import annotations

import json

import numpy as np

from traceforge.config import Config
from traceforge.pipeline import process_input
from traceforge.synthetic.writers import write_images, write_video

from scenetools import trace_errors, triplet_files


def test_rgb_video_gives_2d_chunks_with_correct_tracks(scene, tmp_path):
    seq = scene(width=320, height=240, n_frames=40, camera="static", object_motion=[(5, 30)], seed=5)
    write_video(tmp_path / "clip.mp4", seq.rgb, seq.fps)
    cfg = Config()
    cfg.chunk.method = "fixed"
    cfg.chunk.window = 40
    out = tmp_path / "out"
    m = process_input(tmp_path / "clip.mp4", out, "clip", cfg)
    # query frames 0, 5, ..., 30 (e - f >= 8); 35 leaves 5 frames
    assert m["status"] == "done" and m["n_chunks"] == 1 and m["n_2d"] == m["n_triplets"] == 7 and m["n_3d"] == 0
    keys = triplet_files(out, "clip")
    assert keys == [f"clip-0000-{f:06d}" for f in range(0, 31, 5)]
    for key, f in zip(keys, range(0, 31, 5)):
        check_2d_triplet(seq, out / "clip", key, f)


def check_2d_triplet(seq, folder, key, f):
    """A 2D triplet against the exact tracks of its own reference frame f."""
    e = trace_errors(seq, folder, key)
    meta = e["meta"]
    assert meta["ref_frame"] == f and meta["frames"] == [f, 40] and meta["chunk_frames"] == [0, 40]
    assert meta["mode"] == "2d" and meta["scale"] is None and ("parallax" in meta["reason"] or "no depth" in meta["reason"])
    assert meta["depth"] is None and not (folder / f"{key}.depth.png").exists()
    # H.264 at crf 12 costs a little accuracy; still well under a pixel at the median
    assert np.median(e["uv_err"]) <= 1.0, (key, np.median(e["uv_err"]))
    moving = e["gt"]["moving"]
    mv = e["raw"]["vis"][:, moving] & e["gt"]["vis"][:, moving]
    if f < 30:  # the box moves over frames 5..30: later grids see it still
        assert moving.sum() >= 10
        err_m = np.linalg.norm(e["raw"]["uv"][:, moving] - e["gt"]["uv"][:, moving], axis=-1)[mv]
        assert np.median(err_m) <= 1.5, key
    trace = np.load(folder / f"{key}.trace.npy")
    valid = np.load(folder / f"{key}.valid.npy")
    assert np.isnan(trace[..., 2]).all()  # never invented depth
    assert np.isfinite(trace[valid][:, :2]).all()
    # The static camera: the trace of a moving point ends where the ground truth ends
    last = e["gt"]["uv"][-1, moving]
    ok = valid[moving, -1] & e["gt"]["vis"][-1, moving]
    if ok.any():
        assert np.median(np.linalg.norm(trace[moving, -1, :2][ok] - last[ok], axis=-1)) <= 1.5


def test_image_folder_input(scene, tmp_path):
    seq = scene(width=160, height=120, n_frames=12, camera="static", object_motion=[(2, 10)], seed=6)
    write_images(tmp_path / "frames", seq.rgb)
    cfg = Config()
    cfg.chunk.method = "fixed"
    cfg.chunk.window = 12
    m = process_input(tmp_path / "frames", tmp_path / "out", "frames", cfg)
    assert m["n_chunks"] == 1 and m["kind"] == "images"
    meta = json.loads((tmp_path / "out" / "frames" / "frames-0000-000000.json").read_text())
    assert meta["mode"] == "2d"
