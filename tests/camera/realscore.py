"""Real RGB-D recordings as plain RGB input, and every written triplet scored against their ground truth.

Used by ``test_colmap_real.py`` (and runnable by hand: ``python tests/camera/realscore.py OUT_DIR``
prints the table for an existing output). A recording is fed as a new user would: an image folder of
its colour frames (links, not copies: the shared data may not be redistributed) with a
``traceforge.json`` sidecar holding K (and TUM's ``dist``), so no depth reaches the pipeline.

Figures, per triplet (reference frame f, frames [f, end)):

* rotation: median over the frames of the angle of ``est @ gt^-1`` (scale-free);
* translation: the estimated camera centres scaled by the one least-squares factor that best fits the
  true ones (monocular scale is unknown), median distance over the frames, as % of the true camera
  path over the triplet's frames;
* depth AbsRel: the triplet's ``depth.png`` scaled by the median ratio to the sensor depth of frame f
  (undistorted as the colour is), mean |s*d - d_gt| / d_gt over the pixels where both are valid;
* trace depth: the depth Z of the trace's points in the reference frame (``uvz_ref[0]``, what a 3D
  triplet's traces start from), scaled the same way against the sensor depth read at their pixels,
  median and 90th percentile of |s*Z - Z_gt| / Z_gt (the depth map's AbsRel does not see these: a
  point's depth comes from its own triangulation, not always from the map).
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from traceforge import geometry as geo
from traceforge.evaluate import read_pose_file
from traceforge.rawfile import read_raw


def rgb_only_folder(src: Path, dst: Path, n_frames: int | None = None) -> Path:
    """An image folder of ``src``'s colour frames (symlinks, in rgb.txt order) with a K (+ dist) sidecar."""
    dst.mkdir(parents=True, exist_ok=True)
    rows = [ln.split() for ln in (src / "rgb.txt").read_text().splitlines() if ln.strip() and not ln.startswith("#")]
    for i, (_, name) in enumerate(rows[:n_frames]):
        # zero-padded index names: the reader's natural order is then the recording's order
        os.symlink(src / name, dst / f"{i:05d}{Path(name).suffix}")
    if (src / "traceforge.json").is_file():  # TUM fr1: published K and plumb_bob distortion
        sc = json.loads((src / "traceforge.json").read_text())
    else:  # 7-Scenes in TUM layout: calibration.txt "fx fy cx cy", no distortion
        fx, fy, cx, cy = map(float, (src / "calibration.txt").read_text().split()[:4])
        sc = {"K": [[fx, 0, cx], [0, fy, cy], [0, 0, 1]], "fps": 30}
    (dst / "traceforge.json").write_text(json.dumps(sc))
    return dst


def sensor_depth(src: Path, frames: set[int]) -> dict[int, np.ndarray]:
    """The recording's own depth (metres) of ``frames``, undistorted exactly as the pipeline undistorts
    colour (the TUM reader + sidecar, nearest-neighbour remap)."""
    from traceforge.io import open_source

    out = {}
    src_ = open_source(src)
    try:
        for f in src_.frames():
            if f.index in frames:
                out[f.index] = f.depth
            if len(out) == len(frames):
                break
    finally:
        src_.close()
    return out


@dataclass
class TripletScore:
    key: str
    frames: tuple[int, int]  # [ref, end)
    mode: str
    reason: str | None
    rot_deg: float = np.nan
    trans_pct: float = np.nan
    abs_rel: float = np.nan
    trace_rel: float = np.nan  # median over the reference frame's trace points
    trace_rel_p90: float = np.nan

    def line(self) -> str:
        if self.mode != "3d":
            return f"{self.key}: 2d ({self.reason})"
        return (f"{self.key}: rot {self.rot_deg:.2f} deg, trans {self.trans_pct:.1f} % of path, "
                f"AbsRel {100 * self.abs_rel:.1f} %, trace depth {100 * self.trace_rel:.1f} % "
                f"(p90 {100 * self.trace_rel_p90:.1f} %)")


def pose_scores(est: np.ndarray, gt: np.ndarray) -> tuple[float, float]:
    """(median rotation error deg, median centre error % of the true path) of cam_from_ref stacks,
    the estimate scaled by least squares; frames without an estimate are left out."""
    ok = np.all(np.isfinite(est.reshape(len(est), -1)), axis=1)
    rot, _ = geo.pose_errors(est[ok], gt[ok])
    ce, cg = geo.camera_centres(est[ok]), geo.camera_centres(gt[ok])
    s = float((ce * cg).sum() / max((ce * ce).sum(), 1e-12))
    path = float(np.linalg.norm(np.diff(geo.camera_centres(gt), axis=0), axis=1).sum())
    return float(np.median(rot)), float(100 * np.median(np.linalg.norm(s * ce - cg, axis=1)) / max(path, 1e-9))


def abs_rel(est: np.ndarray, gt: np.ndarray) -> float:
    m = (est > 0) & (gt > 0)
    if m.sum() < 100:
        return np.nan
    s = np.median(gt[m] / est[m])
    return float(np.mean(np.abs(s * est[m] - gt[m]) / gt[m]))


def trace_depth_rel(uvz0: np.ndarray, gt: np.ndarray) -> tuple[float, float]:
    """(median, 90th percentile) relative depth error of the trace points ``uvz0`` (N, 3: u, v, Z in the
    reference frame) against the depth map ``gt`` read at their pixels, after one median scale."""
    uvz0 = uvz0.astype(np.float64)
    ok = np.all(np.isfinite(uvz0), -1) & (uvz0[:, 2] > 0)
    zg = np.full(len(uvz0), np.nan)
    zg[ok] = geo.sample_depth(gt, uvz0[ok, :2], 0.05)
    m = ok & np.isfinite(zg) & (zg > 0)
    if m.sum() < 20:
        return np.nan, np.nan
    z = uvz0[m, 2]
    rel = np.abs(np.median(zg[m] / z) * z - zg[m]) / zg[m]
    return float(np.median(rel)), float(np.percentile(rel, 90))


def score_triplets(out_dir: Path, gt_file: Path, depth_src: Path | None = None,
                   color_from_gt: np.ndarray | None = None) -> list[TripletScore]:
    """Every triplet of one video's output folder, scored (depth only with ``depth_src``, a folder whose
    depth the reader gives in the colour camera). ``color_from_gt``: the colour camera's pose in the
    ground truth's camera (7-Scenes' ground truth is the depth camera's), else the same camera."""
    manifest = json.loads((out_dir / "manifest.json").read_text())
    _, world_from_cam = read_pose_file(gt_file)
    E = np.eye(4) if color_from_gt is None else np.asarray(color_from_gt, np.float64)
    trips = manifest["triplets"]
    depth = sensor_depth(depth_src, {t["ref_frame"] for t in trips if t["mode"] == "3d"}) if depth_src else {}
    out = []
    for t in trips:
        meta = json.loads((out_dir / f"{t['key']}.json").read_text())
        sc = TripletScore(t["key"], tuple(meta["frames"]), meta["mode"], meta["reason"])
        if meta["mode"] == "3d":
            raw = read_raw(out_dir, t["key"], meta)
            cam_from_world = geo.invert(world_from_cam[raw["frames"]])
            gt = E @ cam_from_world @ geo.invert(cam_from_world[0]) @ geo.invert(E)
            sc.rot_deg, sc.trans_pct = pose_scores(raw["cam_from_ref"].astype(np.float64), gt)
            png = out_dir / f"{t['key']}.depth.png"  # relative units x 1000, 0 = none; absent: no dense map
            if t["ref_frame"] in depth and png.is_file():
                d = cv2.imread(str(png), cv2.IMREAD_UNCHANGED).astype(np.float64)
                sc.abs_rel = abs_rel(d, depth[t["ref_frame"]].astype(np.float64))
            if t["ref_frame"] in depth:
                sc.trace_rel, sc.trace_rel_p90 = trace_depth_rel(raw["uvz_ref"][0],
                                                                 depth[t["ref_frame"]].astype(np.float64))
        out.append(sc)
    return out


def table_row(scores: list[TripletScore]) -> dict:
    three = [s for s in scores if s.mode == "3d"]
    med = (lambda v: float(np.nanmedian(v)) if len(v) and np.isfinite(v).any() else np.nan)
    return {"n": len(scores), "n_3d": len(three), "rot_deg": med([s.rot_deg for s in three]),
            "trans_pct": med([s.trans_pct for s in three]), "abs_rel": med([s.abs_rel for s in three]),
            "worst_rot_deg": max((s.rot_deg for s in three), default=np.nan),
            "worst_abs_rel": max((s.abs_rel for s in three if np.isfinite(s.abs_rel)), default=np.nan),
            "trace_rel": med([s.trace_rel for s in three]),
            "worst_trace_rel": max((s.trace_rel for s in three if np.isfinite(s.trace_rel)), default=np.nan)}


if __name__ == "__main__":
    # python tests/camera/realscore.py OUT/<video_id> redkitchen_tum|tum_fr1_rpy [VIEW]: the table of an
    # existing output (7-Scenes: VIEW, a folder test_real_rgbd.calibrated_view made, for registered depth)
    import sys

    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
    from test_real_rgbd import COLOR_FROM_DEPTH

    shared = Path(__file__).resolve().parents[3] / "shared" / "data" / "real"
    out, name = Path(sys.argv[1]), sys.argv[2]
    src = shared / name
    if name == "tum_fr1_rpy":
        scores = score_triplets(out, src / "groundtruth_per_frame_corrected.txt", src)
    else:
        view = Path(sys.argv[3]) if len(sys.argv) > 3 else None
        scores = score_triplets(out, src / "groundtruth.txt", view, COLOR_FROM_DEPTH)
    print("\n".join(s.line() for s in scores))
    print(table_row(scores))
