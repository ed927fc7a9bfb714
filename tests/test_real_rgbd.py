"""The real RGB-D sequence (7-Scenes redkitchen, TUM layout) against its ground-truth poses.

7-Scenes stores colour and depth as two Kinect v1 cameras saw them, unregistered, and its ground
truth is the depth camera's path (KinectFusion). The test describes the rig in a sidecar with the
calibration the 7-Scenes literature uses: colour focal 525 px at the image centre, depth focal 585 px
(the dataset's own note), and the depth-to-colour transform of the LIRIS Kinect calibration that
Brachmann et al. apply to 7-Scenes (visloc_pseudo_gt_limitations). Our poses are the colour
camera's, so the ground truth is moved into the colour camera (``E gt E^-1``) before comparing.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from traceforge import geometry as geo
from traceforge.depth_icp import depth_residual, icp_step
from traceforge.config import Config
from traceforge.io import open_source
from traceforge.io.tum import read_tum_groundtruth, tum_frame_timestamps
from traceforge.pipeline import process_input
from traceforge.rawfile import read_raw

pytestmark = pytest.mark.real
# The depth audit of each triplet samples every 4th pixel of every 4th row of the probed frame:
# its residuals match those of every 2nd pixel to 0.1 mm, with the same verdicts (88 -> 51 s).
PROBE_STEP = 4

COLOR_K = [[525.0, 0.0, 320.0], [0.0, 525.0, 240.0], [0.0, 0.0, 1.0]]
DEPTH_K = [[585.0, 0.0, 320.0], [0.0, 585.0, 240.0], [0.0, 0.0, 1.0]]
COLOR_FROM_DEPTH = [
    [9.9996518012567637e-01, 2.6765126468950343e-03, -7.9041012313000904e-03, -2.5558943178152542e-02],
    [-2.7409311281316700e-03, 9.9996302803027592e-01, -8.1504520778013286e-03, 1.0109636268061706e-04],
    [7.8819942130445332e-03, 8.1718328771890631e-03, 9.9993554558014031e-01, 2.0318321729487039e-03],
    [0.0, 0.0, 0.0, 1.0],
]


def calibrated_view(src, dst):
    """The sequence's files linked (not copied) into ``dst``, with the rig's sidecar beside them."""
    dst.mkdir()
    for name in ("rgb.txt", "depth.txt", "groundtruth.txt", "rgb", "depth"):
        (dst / name).symlink_to(src / name)
    (dst / "traceforge.json").write_text(json.dumps(
        {"K": COLOR_K, "depth_K": DEPTH_K, "color_from_depth": COLOR_FROM_DEPTH}))
    return dst


def test_redkitchen_chunks_are_metric_3d_with_accurate_poses(shared_data, tmp_path):
    folder = shared_data / "real" / "redkitchen_tum"
    view = calibrated_view(folder, tmp_path / "redkitchen")
    out = tmp_path / "out"
    cfg = Config()
    cfg.chunk.method = "fixed"  # a still kitchen filmed by a moving camera: no motion events
    cfg.chunk.query_stride = 10  # 5 triplets a chunk, each checked from its own reference frame (5: 9)
    m = process_input(view, out, "redkitchen", cfg)
    assert m["status"] == "done" and m["n_chunks"] >= 3
    gt_ts, gt_c2w = read_tum_groundtruth(folder)
    frame_ts = tum_frame_timestamps(folder)
    raw_depth = {f.index: f.depth for f in open_source(folder).frames()}  # as the depth camera saw it
    E, K_d = np.array(COLOR_FROM_DEPTH), np.array(DEPTH_K)
    lines, consistent, bad = [], [], []
    for c in m["triplets"]:  # every triplet, against the ground truth from its own reference frame
        meta = json.loads((out / "redkitchen" / f"{c['key']}.json").read_text())
        assert meta["mode"] == "3d" and meta["scale"] == "metric", meta["reason"]
        raw = read_raw(out / "redkitchen", c["key"], meta)
        frames = raw["frames"]
        w2c = geo.invert(gt_c2w[np.searchsorted(gt_ts, frame_ts[frames])])
        gt_depth_cam = w2c @ np.linalg.inv(w2c[0])  # cam_from_ref of the depth camera
        gt = E @ gt_depth_cam @ np.linalg.inv(E)
        est = raw["cam_from_ref"]
        rot, tr = geo.pose_errors(est, gt)
        ok = np.isfinite(rot)
        assert ok.mean() >= 0.9
        # Does the ground truth agree with the recording's own depth? Compare the depth left between
        # each probed frame and the reference under the ground truth, under the best rigid fit (ICP
        # started at the ground truth), and under our poses.
        res = []
        for k in list(range(8, len(frames), 8)) or [len(frames) - 1]:  # a short last triplet: its end
            d0, dt = raw_depth[int(frames[0])], raw_depth[int(frames[k])]
            _, at_gt, fit = icp_step(d0, dt, K_d, init=gt_depth_cam[k], step=PROBE_STEP)
            ours = np.linalg.inv(E) @ est[k] @ E if ok[k] else None
            res.append((at_gt, fit, depth_residual(d0, dt, K_d, ours, step=PROBE_STEP) if ours is not None else np.nan))
        r_gt, r_fit, r_ours = np.nanmedian(np.array(res), axis=0)
        consistent.append(r_gt <= 1.5 * r_fit)
        lines.append(f"{c['key']}: rot {np.median(rot[ok]):.3f} deg, trans {100 * np.median(tr[ok]):.2f} cm; "
                     f"depth residual: ground truth {1000 * r_gt:.1f} mm, best fit {1000 * r_fit:.1f} mm, "
                     f"ours {1000 * r_ours:.1f} mm")
        med_rot, med_tr = np.median(rot[ok]), np.median(tr[ok])
        depth_ok = r_ours <= 1.05 * r_gt  # our poses fit the recording's depth at least as well as it does
        if meta["ref_frame"] == meta["chunk_frames"][0]:  # chunk-start triplets: the chunk-level bounds
            if consistent[-1]:  # the bound
                good = med_rot <= 1.0 and med_tr <= 0.03
            else:
                # A ground truth that its own depth contradicts (frames 96-143: a 1.4 deg jump at frame
                # 122 that neither depth nor colour shows; see scripts/audit_tum_groundtruth.py) cannot
                # arbitrate to 1 degree. Our poses must then fit the depth at least as well as it does.
                good = depth_ok and med_rot <= 2.0 and med_tr <= 0.04
        else:
            # Later query frames inside 96-143 see the same defective ground truth from nearer to (or
            # past) the jump, and the probe that tells a consistent ground truth looks at fewer frames;
            # measured up to 2.2 deg / 5.3 cm there while our depth residual stays at or below the ground
            # truth's. So: the ground-truth bound, or the depth arbitrates within 2.5 deg / 6 cm.
            good = (consistent[-1] and med_rot <= 1.0 and med_tr <= 0.03) or (
                depth_ok and med_rot <= 2.5 and med_tr <= 0.06)
        bad += [] if good else [lines[-1]]
    print("\n".join(lines))
    assert not bad, bad
    assert sum(consistent) >= 2, lines
