"""The COLMAP (RGB-only) path on real footage with ground truth: the shared RGB-D recordings fed as plain
image folders (colour only, a K sidecar, TUM's distortion), through ``process_input`` with
``--pose colmap --chunking fixed``, every triplet scored (tests/camera/realscore.py: rotation,
translation scaled per triplet as % of its camera path, depth AbsRel against the sensor's registered
depth).

Issue 33's must-holds: every triplet that claims 3D is within 1.5 deg and 10 % AbsRel; fr1_rpy never
makes a wrong 3D claim. The depth a 3D triplet's traces start from (their reference-frame Z, which is
not the depth map's: most points take their own triangulation) is scored too, and bounded loosely on
redkitchen (median error of a triplet's points at most 15 %). 7-Scenes' ground truth is the depth
camera's; it is moved into the colour camera (``E gt E^-1``) and the colour camera's own K is given
(525 px; calibration.txt's 585 px is the depth camera's), both from tests/test_real_rgbd.py, whose
sidecar also registers the depth for AbsRel.
Over frames 96-143 that ground truth disagrees with the recording's own depth and colour (a 1.4 deg
step at frame 122; docs/rgbd.md): no estimate can be scored to 1.5 deg there, so triplets reaching
into it get test_real_rgbd's bound for those frames (2.5 deg). (Measured: they are 1.2-2.4 deg off
that ground truth, while our poses and the RGB-D sensor backend's agree to 0.93 deg median there.)

CI cost: one triplet every 10 frames (5 a chunk; the default 5 gives 9 and doubles the tracking);
every triplet produced is scored. The default stride's figures are in docs/colmap.md.
"""

from __future__ import annotations

import time

import pytest

pytest.importorskip("pycolmap")

from realscore import rgb_only_folder, score_triplets, table_row  # noqa: E402
from test_real_rgbd import COLOR_FROM_DEPTH, COLOR_K, calibrated_view  # noqa: E402

from traceforge.config import Config  # noqa: E402
from traceforge.pipeline import process_input  # noqa: E402

pytestmark = pytest.mark.real
GT_DEFECT = (96, 144)  # redkitchen frames whose ground truth its own depth contradicts (docs/rgbd.md)


def run(folder, out, name, query_stride=10, **colmap):
    cfg = Config()
    cfg.pose, cfg.chunk.method = "colmap", "fixed"
    cfg.chunk.query_stride = query_stride
    for k, v in colmap.items():
        setattr(cfg.colmap, k, v)
    t0 = time.perf_counter()
    m = process_input(folder, out, name, cfg)
    assert m["status"] == "done", m
    return m, time.perf_counter() - t0


def report(name, scores, wall):
    row = table_row(scores)
    print(f"\n{name} ({wall:.0f} s):\n" + "\n".join(s.line() for s in scores) + f"\n{row}")
    return row


def test_redkitchen_rgb_only(shared_data, tmp_path):
    src = shared_data / "real" / "redkitchen_tum"
    folder = rgb_only_folder(src, tmp_path / "redkitchen")
    (folder / "traceforge.json").write_text(f'{{"K": {COLOR_K}, "fps": 30}}')
    m, wall = run(folder, tmp_path / "out", "rk")
    scores = score_triplets(tmp_path / "out" / "rk", src / "groundtruth.txt",
                            calibrated_view(src, tmp_path / "view"), COLOR_FROM_DEPTH)
    row = report("redkitchen_tum", scores, wall)
    assert row["n"] == 15
    for s in scores:
        if s.mode != "3d":
            assert s.reason  # 2D says why
            continue
        bound = 2.5 if s.frames[1] > GT_DEFECT[0] and s.frames[0] < GT_DEFECT[1] else 1.5
        assert s.rot_deg <= bound, s.line()
        assert s.abs_rel <= 0.10, s.line()  # NaN fails too: every 3D triplet here has a checked map
        assert s.trace_rel <= 0.15, s.line()  # the traces' own depth (measured 3.3-10.9 %, median 5.5 %)


def test_fr1_rpy_rgb_only(shared_data, tmp_path):
    src = shared_data / "real" / "tum_fr1_rpy"
    folder = rgb_only_folder(src, tmp_path / "rpy")
    m, wall = run(folder, tmp_path / "out", "rpy")
    scores = score_triplets(tmp_path / "out" / "rpy", src / "groundtruth_per_frame_corrected.txt", src)
    row = report("tum_fr1_rpy", scores, wall)
    assert row["n"] == 18
    for s in scores:  # never a wrong 3D claim; a 2D triplet says why
        if s.mode == "3d":
            assert s.rot_deg <= 1.5 and not s.abs_rel > 0.10, s.line()  # NaN: no dense map to score
        else:
            assert s.reason


def test_fr1_rpy_wrong_reconstructions_are_caught(shared_data, tmp_path):
    """With the structure from motion's own gates loosened (10 % of frames registered, 0.5 deg of
    parallax), fr1_rpy's chunks get through them with wrong cameras and depth (measured before issue
    33's checks, query stride 5: 12 of 33 triplets 3D, 11 of them 1.0-3.1 deg off, 23-71 % AbsRel);
    the checks against the image motion and the sparse points must still keep every wrong one 2D,
    saying why (now: 0 of 33). One triplet a chunk here (the checks are the same for each query frame)."""
    src = shared_data / "real" / "tum_fr1_rpy"
    folder = rgb_only_folder(src, tmp_path / "rpy")
    m, wall = run(folder, tmp_path / "out", "rpy", query_stride=0, min_registered=0.1, min_parallax_deg=0.5)
    scores = score_triplets(tmp_path / "out" / "rpy", src / "groundtruth_per_frame_corrected.txt", src)
    report("tum_fr1_rpy, loose gates", scores, wall)
    assert len(scores) == 4
    for s in scores:
        if s.mode == "3d":
            assert s.rot_deg <= 1.5 and not s.abs_rel > 0.10, s.line()  # NaN: no dense map to score
        else:
            assert s.reason
