"""scripts/audit_tum_groundtruth.py finds a ground-truth glitch planted in a synthetic recording."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import cv2
import numpy as np

from traceforge.synthetic.writers import write_tum

SCRIPT = Path(__file__).resolve().parents[2] / "scripts" / "audit_tum_groundtruth.py"


def load_script():
    spec = importlib.util.spec_from_file_location("audit_tum_groundtruth", SCRIPT)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_planted_jump_is_flagged_and_only_it(scene, tmp_path):
    seq = scene(width=320, height=240, n_frames=24, camera="orbit", object_motion=[], seed=5)
    gt = seq.cam_from_world.copy()
    # From frame 15 on, the "ground truth" is turned 1.5 degrees about the camera's y axis: one
    # frame's step is wrong, as if the tracker that made it had slipped once.
    jump = np.eye(4)
    jump[:3, :3] = cv2.Rodrigues(np.array([0.0, np.radians(1.5), 0.0]))[0]
    gt[15:] = jump @ gt[15:]
    write_tum(tmp_path / "rec", seq.rgb, seq.depth, seq.K, seq.fps, cam_from_world=gt)
    r = load_script().audit(tmp_path / "rec", flag_deg=0.75, window=12)
    assert r["flagged"] == [15], r["flagged"]
    honest = [s for s in r["steps"] if s["frame"] != 15]
    assert max(s["gt_vs_colour"] for s in honest) < 0.2 and max(s["gt_vs_icp"] for s in honest) < 0.2
    # The window holding the jump: its ground truth misfits the depth; the window before it does not.
    w = {x["start"]: x for x in r["windows"]}
    assert w[0]["gt_mm"] < 1.5 * w[0]["fit_mm"] + 0.5 and w[0]["fit_vs_gt_deg"] < 0.2
    assert w[12]["gt_mm"] > 3 * w[12]["fit_mm"] and 1.0 < w[12]["fit_vs_gt_deg"] < 2.0, w[12]
