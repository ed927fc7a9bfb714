"""Scoring written chunks against a ground truth: camera poses and the stillness of a static scene.

Used by the real-data tests and the benches, so both report the same figures.

* **Pose**: for every frame of a 3D chunk, the rotation angle of ``est @ gt^-1`` and the distance
  between the estimated and true camera centres, where ``gt`` is the ground truth's motion from the
  chunk's reference frame (``cam_from_ref``).
* **Stillness**: in a static scene every lifted trace point should stay where it was in the
  reference camera. A point's drift is the distance, in the reference camera, between its position
  at its last valid frame and at its first, divided by its depth there.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from . import geometry as geo
from .rawfile import read_raw


@dataclass
class ChunkScore:
    key: str
    frames: tuple[int, int]
    mode: str
    reason: str | None
    rot_deg: np.ndarray  # (T,) NaN where the chunk has no pose
    trans_m: np.ndarray  # (T,)
    drift: np.ndarray  # (n_points,) relative drift of the points valid in the reference frame

    def line(self) -> str:
        if self.mode != "3d":
            return f"{self.key} {self.frames}: {self.mode} ({self.reason})"
        r, t = np.nanmedian(self.rot_deg), 100 * np.nanmedian(self.trans_m)
        d = 100 * np.percentile(self.drift, [50, 90]) if len(self.drift) else [np.nan] * 2
        return (f"{self.key} {self.frames}: rot {r:.2f} deg, trans {t:.2f} cm, "
                f"stillness median {d[0]:.2f}% p90 {d[1]:.2f}% ({len(self.drift)} points)")


def read_pose_file(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """TUM pose lines ``timestamp tx ty tz qx qy qz qw`` -> (timestamps (N,), world_from_cam (N, 4, 4))."""
    v = np.loadtxt(path, comments="#", ndmin=2)
    T = np.tile(np.eye(4), (len(v), 1, 1))
    T[:, :3, :3] = geo.quat_to_matrix(v[:, 4:8])
    T[:, :3, 3] = v[:, 1:4]
    return v[:, 0], T


def stillness(uvz_ref: np.ndarray, valid: np.ndarray, K: np.ndarray) -> np.ndarray:
    """Relative drift of each point valid in the reference frame and in at least one later frame."""
    p = geo.lift(uvz_ref[..., :2].astype(np.float64), uvz_ref[..., 2].astype(np.float64), K)
    out = []
    for n in np.flatnonzero(valid[0]):
        later = np.flatnonzero(valid[1:, n])
        if len(later):
            last = later[-1] + 1
            out.append(np.linalg.norm(p[last, n] - p[0, n]) / p[0, n, 2])
    return np.asarray(out)


def score_chunks(out_dir: Path, gt_world_from_cam: np.ndarray) -> list[ChunkScore]:
    """Scores of every chunk written in ``out_dir`` (one video's folder), each from its first triplet
    (reference frame = the chunk's start); ``gt_world_from_cam`` is indexed by source frame."""
    manifest = json.loads((out_dir / "manifest.json").read_text())
    scores = []
    for c in manifest["chunks"]:
        key = c["triplets"][0]
        meta = json.loads((out_dir / f"{key}.json").read_text())
        raw = read_raw(out_dir, key, meta)
        frames = raw["frames"]
        cam_from_world = geo.invert(gt_world_from_cam[frames])
        gt = cam_from_world @ geo.invert(cam_from_world[0])
        if meta["mode"] == "3d":
            rot, tr = geo.pose_errors(raw["cam_from_ref"], gt)
            uvz = raw["uvz_ref"]
            drift = stillness(uvz, np.all(np.isfinite(uvz), axis=-1), np.array(meta["K"]))
        else:
            rot = tr = np.full(len(frames), np.nan)
            drift = np.zeros(0)
        scores.append(ChunkScore(key, tuple(meta["frames"]), meta["mode"], meta["reason"],
                                 rot, tr, drift))
    return scores


def summary(scores: list[ChunkScore]) -> dict:
    """Medians over all frames of the 3D chunks, and the worst chunk's stillness."""
    three = [s for s in scores if s.mode == "3d"]
    rot = np.concatenate([s.rot_deg for s in three]) if three else np.array([np.nan])
    tr = np.concatenate([s.trans_m for s in three]) if three else np.array([np.nan])
    med = [np.median(s.drift) for s in three if len(s.drift)]
    p90 = [np.percentile(s.drift, 90) for s in three if len(s.drift)]
    return {"n_chunks": len(scores), "n_3d": len(three),
            "rot_deg": float(np.nanmedian(rot)), "trans_m": float(np.nanmedian(tr)),
            "still_median_max": float(max(med)) if med else float("nan"),
            "still_p90_max": float(max(p90)) if p90 else float("nan")}
