"""Check a TUM RGB-D folder's ground-truth poses against what its own images say, frame by frame.

For every pair of consecutive frames three camera motions are compared:

* the ground truth's step (from ``groundtruth.txt``);
* a **depth-only** step: point-to-plane ICP of frame t's depth against frame t-1's (projective
  association, started from no motion, so it does not lean on the ground truth);
* a **colour** step: corners tracked from t-1 to t with Lucas-Kanade, lifted with t-1's depth,
  registered by PnP with RANSAC (the sensor backend's estimator).

A frame where the ground truth disagrees with both image-based steps by more than ``--flag-deg``
while they agree with each other is a ground-truth glitch, not a tracking failure: two different
sensors say the camera did something else. Per window of ``--window`` frames it also prints the
depth misfit (median point-to-plane distance to the window's first frame) under the ground truth and
under the best rigid fit: a ground truth that is right leaves about the sensor's noise.

    .venv/bin/python scripts/audit_tum_groundtruth.py ../shared/data/real/redkitchen_tum
"""

from __future__ import annotations

import argparse
from pathlib import Path

import cv2
import numpy as np

from traceforge import geometry as geo
from traceforge.depth_icp import icp_step
from traceforge.camera.sensor import register_to_reference, valid_depth
from traceforge.config import Config
from traceforge.io import open_source
from traceforge.io.tum import read_tum_groundtruth, tum_frame_timestamps
from traceforge.tracking.lk import LKTracker


def colour_step(grey_prev, grey_t, depth_prev, K, cfg: Config) -> np.ndarray | None:
    """``cam_t_from_cam_prev`` from LK-tracked corners and PnP, or None when it fails."""
    c = cv2.goodFeaturesToTrack(grey_prev, 1000, 0.01, 8)
    if c is None:
        return None
    uv0 = c.reshape(-1, 2).astype(np.float32)
    uv, vis = LKTracker(cfg).track_range([grey_prev, grey_t], 0, 2, uv0, ref_refine=False)
    uv1, ok = uv[1], vis[1].copy()
    z = geo.sample_depth(depth_prev, uv0, cfg.camera.depth_edge_tol)
    ok &= valid_depth(z, cfg.camera)
    obj = geo.lift(uv0[ok].astype(np.float64), z[ok], K)
    pose, _ = register_to_reference(obj, uv1[ok].astype(np.float64), K, cfg.camera)
    return pose


def angle(a: np.ndarray, b: np.ndarray) -> float:
    """Rotation between two 4x4 poses, degrees (NaN when either is unknown)."""
    return float(geo.pose_errors(a[None], b[None])[0][0])


def audit(folder: Path, flag_deg: float = 0.75, window: int = 48) -> dict:
    """``{"steps": [{frame, gt_deg, gt_vs_icp, gt_vs_colour, icp_vs_colour, flagged}], "windows":
    [{start, gt_mm, fit_mm, fit_vs_gt_deg}], "flagged": [frame, ...]}`` (angles in degrees)."""
    cfg = Config()
    src = open_source(folder)
    K = src.info.K
    gt_ts, gt_c2w = read_tum_groundtruth(folder)
    w2c = geo.invert(gt_c2w[np.searchsorted(gt_ts, tum_frame_timestamps(folder))])
    prev = ref = None
    steps, per_window = [], {}
    for f in src.frames():
        grey = cv2.cvtColor(f.rgb, cv2.COLOR_RGB2GRAY)
        if f.index % window == 0:
            ref = (f.index, f.depth)
        elif f.index % 4 == 0:  # every 4th frame is plenty for a median
            gt_rel = w2c[f.index] @ geo.invert(w2c[ref[0]])
            fit, res_gt, res_fit = icp_step(ref[1], f.depth, K, init=gt_rel)
            per_window.setdefault(ref[0], []).append((res_gt, res_fit, angle(fit, gt_rel)))
        if prev is not None:
            p_idx, p_grey, p_depth = prev
            gt = w2c[f.index] @ geo.invert(w2c[p_idx])
            icp = icp_step(p_depth, f.depth, K)[0]
            col = colour_step(p_grey, grey, p_depth, K, cfg)
            col = np.full((4, 4), np.nan) if col is None else col
            d_gi, d_gc, d_ic = angle(icp, gt), angle(col, gt), angle(col, icp)
            # Both sensors against the ground truth, while agreeing with each other.
            flag = d_gi > flag_deg and d_gc > flag_deg and d_ic < min(d_gi, d_gc) / 2
            steps.append({"frame": f.index, "gt_deg": float(geo.rotation_angle_deg(gt[:3, :3])), "gt_vs_icp": d_gi,
                          "gt_vs_colour": d_gc, "icp_vs_colour": d_ic, "flagged": flag})
        prev = (f.index, grey, f.depth)
    windows = []
    for start, v in per_window.items():
        gt_r, fit_r, off = np.median(np.array(v), axis=0)
        windows.append({"start": start, "gt_mm": 1000 * gt_r, "fit_mm": 1000 * fit_r, "fit_vs_gt_deg": off})
    return {"steps": steps, "windows": windows, "flagged": [s["frame"] for s in steps if s["flagged"]]}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("folder", type=Path, help="TUM RGB-D folder with groundtruth.txt")
    ap.add_argument("--flag-deg", type=float, default=0.75,
                    help="ground truth vs both image-based steps, degrees, above which a frame is flagged")
    ap.add_argument("--window", type=int, default=48,
                    help="frames per window for the depth check against each window's first frame")
    args = ap.parse_args(argv)
    r = audit(args.folder, args.flag_deg, args.window)
    print(f"{'frame':>5} {'gt step':>8} {'gt-icp':>7} {'gt-col':>7} {'icp-col':>7}  (degrees)")
    for s in r["steps"]:
        mark = "  <- ground truth disagrees with depth and colour" if s["flagged"] else ""
        print(f"{s['frame']:5d} {s['gt_deg']:8.2f} {s['gt_vs_icp']:7.2f} {s['gt_vs_colour']:7.2f} "
              f"{s['icp_vs_colour']:7.2f}{mark}")
    for w in r["windows"]:
        print(f"window from frame {w['start']}: depth against the window's first frame, median point-to-plane "
              f"distance {w['gt_mm']:.1f} mm with the ground-truth poses, {w['fit_mm']:.1f} mm with the best "
              f"rigid fit (ICP from the ground truth), which lies {w['fit_vs_gt_deg']:.2f} deg from it")
    print(f"flagged frames (> {args.flag_deg} deg from both): {r['flagged'] or 'none'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
