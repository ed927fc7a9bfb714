"""Camera motion on TUM fr1_rpy: the sensor backend against open3d's RGB-D odometry, same windows.

    .venv/bin/python bench/bench_tum_odometry.py [FOLDER] [--rolling-shutter S]

FOLDER is a TUM RGB-D folder with ``groundtruth_per_frame_corrected.txt`` (default: the shared
fr1_rpy excerpt). Both run on the same fixed 48-frame windows and are scored the same way
(:mod:`traceforge.evaluate`): per frame, rotation angle and camera-centre distance against the
ground truth's motion from the window's first frame; medians over the frames of 3D chunks.
open3d (``pip install -e '.[viz]'``; Debian needs ``libusb-1.0-0``) chains its hybrid
(photometric + geometric) RGB-D odometry frame to frame on the same undistorted frames TraceForge
reads. Ours is the whole pipeline's time (decode, track, pose, lift, store); open3d's is odometry only.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from traceforge import geometry as geo
from traceforge.config import Config
from traceforge.evaluate import read_pose_file, score_chunks, summary
from traceforge.io import open_source
from traceforge.pipeline import process_input

REPO = Path(__file__).resolve().parents[1]
DEFAULT = REPO.parent / "shared" / "data" / "real" / "tum_fr1_rpy"
WINDOW = 48


def open3d_windows(folder: Path, gt: np.ndarray) -> tuple[list[tuple[np.ndarray, np.ndarray]], float, int]:
    """Per window (rotation deg (T,), translation m (T,)) of chained open3d odometry, seconds a
    frame, and the number of steps open3d reported as failed (kept as no motion)."""
    import open3d as o3d

    src = open_source(folder)
    K = src.info.K
    frames = list(src.frames())
    H, W = frames[0].rgb.shape[:2]
    intr = o3d.camera.PinholeCameraIntrinsic(W, H, K[0, 0], K[1, 1], K[0, 2], K[1, 2])
    opt = o3d.pipelines.odometry.OdometryOption()
    jac = o3d.pipelines.odometry.RGBDOdometryJacobianFromHybridTerm()

    def rgbd(f):
        return o3d.geometry.RGBDImage.create_from_color_and_depth(
            o3d.geometry.Image(np.ascontiguousarray(f.rgb)), o3d.geometry.Image(f.depth),
            depth_scale=1.0, depth_trunc=4.0, convert_rgb_to_intensity=True)

    out, spent, n, failed = [], 0.0, 0, 0
    for s in range(0, len(frames) - 7, WINDOW):
        idx = list(range(s, min(s + WINDOW, len(frames))))
        est = [np.eye(4)]
        prev = rgbd(frames[idx[0]])
        for i in idx[1:]:
            cur = rgbd(frames[i])
            t0 = time.perf_counter()
            ok, cur_from_prev_inv, _ = o3d.pipelines.odometry.compute_rgbd_odometry(
                cur, prev, intr, np.eye(4), jac, opt)
            spent += time.perf_counter() - t0
            n += 1
            # open3d returns the transform that maps source (cur) points into target (prev): prev_from_cur.
            failed += not ok
            step = geo.invert(cur_from_prev_inv) if ok else np.eye(4)
            est.append(step @ est[-1])
            prev = cur
        cfw = geo.invert(gt[idx])
        rot, tr = geo.pose_errors(np.array(est), cfw @ geo.invert(cfw[0]))
        out.append((rot, tr))
    return out, spent / max(n, 1), failed


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("folder", nargs="?", type=Path, default=DEFAULT)
    ap.add_argument("--rolling-shutter", type=float, default=0.03,
                    help="colour and depth readout time, seconds (Kinect v1: about 0.03; 0 = global shutter)")
    args = ap.parse_args()
    _, gt = read_pose_file(args.folder / "groundtruth_per_frame_corrected.txt")
    cfg = Config()
    cfg.pose, cfg.chunk.method, cfg.chunk.window = "sensor", "fixed", WINDOW
    cfg.camera.rolling_shutter_s = cfg.camera.depth_rolling_shutter_s = args.rolling_shutter
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        m = process_input(args.folder, Path(tmp), "bench", cfg)
        ours_s = (time.perf_counter() - t0) / sum(c["frames"][1] - c["frames"][0] for c in m["chunks"])
        scores = score_chunks(Path(tmp) / "bench", gt)
    try:
        o3d_windows, o3d_s, o3d_failed = open3d_windows(args.folder, gt)
    except ImportError:
        o3d_windows = o3d_s = o3d_failed = None
    print(f"input: {args.folder}, {len(scores)} windows of {WINDOW} frames")
    print(f"{'window':>12} | {'ours rot':>9} {'trans':>8} {'3D':>3} {'still med/p90':>14} | "
          f"{'open3d rot':>10} {'trans':>8}")
    for i, s in enumerate(scores):
        o = [np.median(a) for a in o3d_windows[i]] if o3d_windows else (np.nan, np.nan)
        d = 100 * np.percentile(s.drift, [50, 90]) if len(s.drift) else (np.nan, np.nan)
        print(f"{str(s.frames):>12} | {np.nanmedian(s.rot_deg) if s.mode == '3d' else np.nan:8.2f}d "
              f"{100 * np.nanmedian(s.trans_m) if s.mode == '3d' else np.nan:6.2f}cm {s.mode:>3} "
              f"{d[0]:6.2f}/{d[1]:5.2f}% | {o[0]:9.2f}d {100 * o[1]:6.2f}cm")
    sm = summary(scores)
    print(f"ours:   median {sm['rot_deg']:.2f} deg, {100 * sm['trans_m']:.2f} cm over the {sm['n_3d']} "
          f"3D windows; {1000 * ours_s:.1f} ms a frame end to end")
    if o3d_windows:
        r = np.median(np.concatenate([o[0] for o in o3d_windows]))
        t = np.median(np.concatenate([o[1] for o in o3d_windows]))
        print(f"open3d: median {r:.2f} deg, {100 * t:.2f} cm over all windows ({o3d_failed} steps failed); "
              f"{1000 * o3d_s:.1f} ms a frame (odometry only); {o3d_s / ours_s:.1f}x our time")
    else:
        print("open3d: not installed (pip install -e '.[viz]')")
    return 0


if __name__ == "__main__":
    sys.exit(main())
