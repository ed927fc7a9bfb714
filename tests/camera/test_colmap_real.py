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
into it are bounded by 3 deg. Where the shared data also holds the
colour camera's SfM pseudo ground truth (Brachmann et al. 2021, ``groundtruth_sfm.txt``, made by
scripts/import_7scenes_pgt.py), the test scores against that instead, with the must-hold's bounds
everywhere: our poses, the RGB-D sensor backend's and the depth agree with it, not with the original
ground truth, which drifts from it by 0.4 deg by frame 36 and 3.5 deg by frame 144.

CI cost: redkitchen at the default query stride (9 triplets a chunk, the must-hold's); fr1_rpy at
one triplet every 10 frames (its chunks are 2D as a whole, so each query frame says the same);
every triplet produced is scored. The figures are in docs/colmap.md.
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
# The bound there: scored as if it were an estimate against the SfM pseudo ground truth, that ground
# truth is itself 1.3-2.3 deg off over these triplets' windows (0.1-0.9 deg over frames 0-95).
DEFECT_DEG = 3.0
SFM_GT = "groundtruth_sfm.txt"  # the colour camera's SfM pseudo ground truth, where the shared data has it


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
    """At the default query stride (27 triplets), issue 33's must-hold: at least 26 of them 3D, each
    within 1.5 deg and 10 % AbsRel, and over all of them at most 0.5 deg and 5 % of the path (median),
    scored against the colour camera's SfM pseudo ground truth where the shared data has it
    (``groundtruth_sfm.txt``: scripts/import_7scenes_pgt.py). Without it, against 7-Scenes' own
    ground truth, which no estimate meets over frames 96-143 (the bound there is 3 deg) and whose
    translation the metric RGB-D sensor backend itself misses by 6.4 % of the path: no translation
    bound then. Measured (docs/colmap.md): 26 of 27; SfM pseudo ground truth 0.17 deg, 2.6 %, worst
    0.83 deg; 7-Scenes' ground truth 0.32 deg, 6.5 %, worst 2.70 deg (frames 96-143)."""
    src = shared_data / "real" / "redkitchen_tum"
    folder = rgb_only_folder(src, tmp_path / "redkitchen")
    (folder / "traceforge.json").write_text(f'{{"K": {COLOR_K}, "fps": 30}}')
    m, wall = run(folder, tmp_path / "out", "rk", query_stride=5)
    view = calibrated_view(src, tmp_path / "view")
    pgt = src / SFM_GT
    if pgt.is_file():  # the colour camera's own poses: no moving into it
        scores = score_triplets(tmp_path / "out" / "rk", pgt, view)
    else:
        scores = score_triplets(tmp_path / "out" / "rk", src / "groundtruth.txt", view, COLOR_FROM_DEPTH)
    row = report(f"redkitchen_tum against {pgt.name if pgt.is_file() else 'groundtruth.txt'}", scores, wall)
    assert row["n"] == 27 and row["n_3d"] >= 26, [s.line() for s in scores if s.mode != "3d"]
    for s in scores:
        if s.mode != "3d":
            assert s.reason  # 2D says why
            continue
        defect = not pgt.is_file() and s.frames[1] > GT_DEFECT[0] and s.frames[0] < GT_DEFECT[1]
        assert s.rot_deg <= (DEFECT_DEG if defect else 1.5), s.line()
        assert s.abs_rel <= 0.10, s.line()  # NaN fails too: every 3D triplet here has a checked map
        assert s.trace_rel <= 0.15, s.line()  # the traces' own depth (measured 3.2-11.0 %, median 6.2 %)
    if pgt.is_file():
        assert row["rot_deg"] <= 0.5 and row["trans_pct"] <= 5.0, row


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
