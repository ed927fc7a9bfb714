"""Helpers shared by the pipeline tests: reading written chunks and scoring them against ground truth."""

from __future__ import annotations

from pathlib import Path

import numpy as np


def chunk_files(out: Path, video_id: str) -> list[str]:
    """Each chunk's first triplet (reference frame = the chunk's start), in chunk order."""
    import json

    m = json.loads((out / video_id / "manifest.json").read_text())
    return [c["triplets"][0] for c in m["chunks"]]


def video_dir(d: Path, seq, n: int) -> Path:
    """A folder ``d`` of n copies of ``seq`` as ``v0.mp4`` ... (a batch's inputs)."""
    from traceforge.synthetic.writers import write_video

    d.mkdir(parents=True, exist_ok=True)
    for i in range(n):
        write_video(d / f"v{i}.mp4", seq.rgb, seq.fps)
    return d


def triplet_files(out: Path, video_id: str) -> list[str]:
    """Every triplet key, in manifest order."""
    import json

    m = json.loads((out / video_id / "manifest.json").read_text())
    return [t["key"] for t in m["triplets"]]


def trace_errors(seq, folder: Path, key: str) -> dict:
    """Errors of a written triplet against the scene's ground truth, in its own reference frame."""
    import json

    from traceforge import geometry as geo

    meta = json.loads((folder / f"{key}.json").read_text())
    from traceforge.rawfile import read_raw

    raw = read_raw(folder, key, meta)
    a, b = meta["frames"]
    K = np.array(meta["K"])
    W, H = meta["image_size"]
    gt = seq.ground_truth_tracks(geo.grid_points(W, H, 20), ref=a, end=b)
    valid = raw["vis"] & gt["vis"] & np.all(np.isfinite(raw["uvz_ref"]), -1)
    uv_err = np.linalg.norm(raw["uv"] - gt["uv"], axis=-1)[raw["vis"] & gt["vis"]]
    out = {"meta": meta, "raw": raw, "gt": gt, "uv_err": uv_err, "valid": valid}
    if meta["mode"] == "3d":
        xyz = geo.lift(raw["uvz_ref"][..., :2].astype(np.float64), raw["uvz_ref"][..., 2], K)
        epe = np.linalg.norm(xyz - gt["xyz_ref"], axis=-1)
        static = valid & ~gt["moving"][None]
        drift = np.linalg.norm(xyz - xyz[:1], axis=-1)
        out.update(epe=epe[valid], epe_moving=epe[valid & gt["moving"][None]],
                   drift=drift[static & valid[:1]], cam_from_ref=raw["cam_from_ref"], gt_cam=gt["cam_from_ref"])
    return out


def fixed_config(window: int = 24, pose: str = "auto"):
    """A config cutting fixed windows (tests that need known chunk boundaries)."""
    from traceforge.config import Config

    cfg = Config()
    cfg.chunk.method = "fixed"
    cfg.chunk.window = window
    cfg.pose = pose
    return cfg


def tracked(name: str, clip, q: np.ndarray):
    """Tracker ``name`` with the default config, on the frames the pipeline tracks
    (:func:`traceforge.tracking.schedule.frames_to_track`: every frame, by default)."""
    from traceforge.config import Config
    from traceforge.registry import TRACKERS
    from traceforge.tracking.schedule import track_scheduled

    cfg = Config()
    return track_scheduled(TRACKERS.create(name, cfg), clip, q, cfg.track)
