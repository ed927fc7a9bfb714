"""Check a TUM RGB-D folder's ground-truth poses against what its own images say, frame by frame.

For every pair of consecutive frames three camera motions are compared:

* the ground truth's step (from ``groundtruth.txt``);
* a **depth-only** step: point-to-plane ICP of frame t's depth against frame t-1's (projective
  association, started from no motion, so it does not lean on the ground truth);
* a **colour** step: corners tracked from t-1 to t with Lucas-Kanade, lifted with t-1's depth,
  registered by PnP with RANSAC (the sensor backend's estimator).

A frame where the ground truth disagrees with both image-based steps by more than ``--flag-deg``
while they agree with each other is a ground-truth glitch, not a tracking failure: two different
sensors say the camera did something else. Prints the flagged frames and, per axis, how large the
ground truth's rotations are relative to each image-based estimate (1.0 = same size).

    .venv/bin/python scripts/audit_tum_groundtruth.py ../shared/data/real/redkitchen_tum
"""

from __future__ import annotations

import argparse
from pathlib import Path

import cv2
import numpy as np

from traceforge import geometry as geo
from traceforge.camera._depth_icp import depth_residual, icp_step
from traceforge.camera.sensor import register_to_reference, valid_depth
from traceforge.config import Config
from traceforge.io import open_source
from traceforge.io.tum import read_tum_groundtruth, tum_frame_timestamps


def colour_step(grey_prev, grey_t, depth_prev, K, cfg: Config) -> np.ndarray | None:
    """``cam_t_from_cam_prev`` from LK-tracked corners and PnP, or None when it fails."""
    c = cv2.goodFeaturesToTrack(grey_prev, 1000, 0.01, 8)
    if c is None:
        return None
    uv0 = c.reshape(-1, 2).astype(np.float32)
    uv1, st, _ = cv2.calcOpticalFlowPyrLK(grey_prev, grey_t, uv0, None, winSize=(21, 21), maxLevel=3)
    back, st2, _ = cv2.calcOpticalFlowPyrLK(grey_t, grey_prev, uv1, None, winSize=(21, 21), maxLevel=3)
    ok = (st.ravel() == 1) & (st2.ravel() == 1) & (np.linalg.norm(back - uv0, axis=1) < 0.5)
    z = geo.sample_depth(depth_prev, uv0, cfg.camera.depth_edge_tol)
    ok &= valid_depth(z, cfg.camera)
    obj = geo.lift(uv0[ok].astype(np.float64), z[ok], K)
    pose, _ = register_to_reference(obj, uv1[ok].astype(np.float64), K, cfg.camera)
    return pose


def rotvec_deg(T: np.ndarray) -> np.ndarray:
    return np.degrees(cv2.Rodrigues(T[:3, :3])[0].ravel())


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("folder", type=Path, help="TUM RGB-D folder with groundtruth.txt")
    ap.add_argument("--flag-deg", type=float, default=0.75,
                    help="ground truth vs both image-based steps, degrees, above which a frame is flagged")
    ap.add_argument("--window", type=int, default=48,
                    help="frames per window for the depth check against each window's first frame")
    args = ap.parse_args(argv)
    cfg = Config()
    src = open_source(args.folder)
    K = src.info.K
    gt_ts, gt_c2w = read_tum_groundtruth(args.folder)
    w2c = geo.invert(gt_c2w[np.searchsorted(gt_ts, tum_frame_timestamps(args.folder))])
    prev = ref = None
    rows = []
    windows: dict[int, list[tuple[float, float, float]]] = {}
    for f in src.frames():
        grey = cv2.cvtColor(f.rgb, cv2.COLOR_RGB2GRAY)
        if f.index % args.window == 0:
            ref = (f.index, f.depth)
        elif f.index % 4 == 0:  # every 4th frame is plenty for a median
            gt_rel = w2c[f.index] @ geo.invert(w2c[ref[0]])
            fit, res_fit = icp_step(ref[1], f.depth, K, init=gt_rel)
            windows.setdefault(ref[0], []).append(
                (depth_residual(ref[1], f.depth, K, gt_rel), res_fit, float(geo.pose_errors(fit[None], gt_rel[None])[0][0])))
        if prev is not None:
            p_idx, p_grey, p_depth = prev
            gt = w2c[f.index] @ geo.invert(w2c[p_idx])
            icp, _ = icp_step(p_depth, f.depth, K)
            col = colour_step(p_grey, grey, p_depth, K, cfg)
            col = np.full((4, 4), np.nan) if col is None else col
            rows.append((f.index, gt, icp, col))
        prev = (f.index, grey, f.depth)
    flagged = []
    print(f"{'frame':>5} {'gt step':>8} {'gt-icp':>7} {'gt-col':>7} {'icp-col':>7}  (degrees)")
    for t, gt, icp, col in rows:
        d_gi = float(geo.pose_errors(icp[None], gt[None])[0][0])
        d_gc = float(geo.pose_errors(col[None], gt[None])[0][0])
        d_ic = float(geo.pose_errors(col[None], icp[None])[0][0])
        mark = ""
        if d_gi > args.flag_deg and d_gc > args.flag_deg and d_ic < min(d_gi, d_gc) / 2:
            flagged.append(t)
            mark = "  <- ground truth disagrees with depth and colour"
        print(f"{t:5d} {float(geo.rotation_angle_deg(gt[:3, :3])):8.2f} {d_gi:7.2f} {d_gc:7.2f} {d_ic:7.2f}{mark}")
    g = np.array([rotvec_deg(r[1]) for r in rows])
    for name, k in (("depth ICP", 2), ("colour PnP", 3)):
        e = np.array([rotvec_deg(r[k]) if np.isfinite(r[k]).all() else np.full(3, np.nan) for r in rows])
        ok = np.isfinite(e).all(1)
        ratio = [float(np.dot(g[ok, a], g[ok, a]) / np.dot(e[ok, a], g[ok, a])) for a in range(3)]
        print(f"ground-truth rotation size / {name} (x, y, z axes): " + ", ".join(f"{x:.2f}" for x in ratio))
    for start, v in windows.items():
        a = np.median(np.array(v), axis=0)
        print(f"window from frame {start}: depth vs the window's first frame, median point-to-plane distance "
              f"{1000 * a[0]:.1f} mm with the ground-truth poses, {1000 * a[1]:.1f} mm with the best rigid fit "
              f"(ICP from the ground truth), which lies {a[2]:.2f} deg from it")
    print(f"flagged frames (> {args.flag_deg} deg from both): {flagged or 'none'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
