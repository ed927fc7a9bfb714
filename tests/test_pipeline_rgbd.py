"""RGB-D inputs (TUM folder, MCAP) against the synthetic scene's ground truth."""

from __future__ import annotations

import json

import numpy as np
import pytest

from traceforge import geometry as geo
from traceforge.config import Config
from traceforge.pipeline import process_input
from traceforge.rawfile import read_raw
from traceforge.synthetic.writers import write_mcap, write_tum

from scenetools import chunk_files, trace_errors, triplet_files

# chunk.query_stride 5, query_min_frames 8 in 24-frame windows: f = s, s+5, s+10, s+15 (s+20 leaves 4 frames)
REF_FRAMES = [0, 5, 10, 15, 24, 29, 34, 39]


def cfg24() -> Config:
    cfg = Config()
    cfg.chunk.method = "fixed"
    cfg.chunk.window = 24
    return cfg


def check_chunks(seq, out, video_id, depth_tol=0.0006):
    """Every triplet against the ground truth of its own reference frame; returns per-triplet
    (median EPE m, median drift m, median uv error px)."""
    import cv2

    keys = triplet_files(out, video_id)
    assert keys == [f"{video_id}-{f // 24:04d}-{f:06d}" for f in REF_FRAMES]
    manifest = json.loads((out / video_id / "manifest.json").read_text())
    assert [c["triplets"] for c in manifest["chunks"]] == [keys[:4], keys[4:]]
    stats = []
    for key, f in zip(keys, REF_FRAMES):
        e = trace_errors(seq, out / video_id, key)
        m = e["meta"]
        assert m["mode"] == "3d" and m["scale"] == "metric", m["reason"]
        assert m["ref_frame"] == f and m["frames"] == [f, (f // 24 + 1) * 24] and m["chunk"] == f // 24
        assert m["chunk_frames"] == [f // 24 * 24, (f // 24 + 1) * 24] and m["query"] == (f % 24) // 5
        assert np.allclose(e["cam_from_ref"][0], np.eye(4)) and e["raw"]["frames"][0] == f
        depth = cv2.imread(str(out / video_id / f"{key}.depth.png"), cv2.IMREAD_UNCHANGED) / 1000.0
        # its own frame's depth: mm rounding (depth_tol); registered depth is resampled from a
        # narrower camera, so compare where both exist
        both = (depth > 0) & (seq.depth[f] > 0)
        assert both.mean() > 0.6 and np.median(np.abs(depth[both] - seq.depth[f][both])) <= depth_tol
        assert np.median(e["epe"]) <= 0.01, f"{key}: median 3D EPE {np.median(e['epe']):.4f} m"
        assert np.median(e["drift"]) <= 0.005 and np.percentile(e["drift"], 90) <= 0.01
        assert np.median(e["uv_err"]) <= 1.0
        assert e["epe_moving"].size > 20 and np.median(e["epe_moving"]) <= 0.02
        rot, tr = geo.pose_errors(e["cam_from_ref"], e["gt_cam"])
        assert np.median(rot) < 0.2 and np.median(tr) < 0.005
        # the retimed trace is the per-frame trace sampled at the recorded times
        trace = np.load(out / video_id / f"{key}.trace.npy")
        valid = np.load(out / video_id / f"{key}.valid.npy")
        assert trace.shape == (400, 32, 3) and trace.dtype == np.float32 and valid.shape == (400, 32)
        assert np.all(np.isfinite(trace[valid]))
        t = np.array(m["retime"]["t"])
        assert t[0] == 0 and t[-1] == m["frames"][1] - m["frames"][0] - 1 and np.all(np.diff(t) >= 0)
        stats.append((float(np.median(e["epe"])), float(np.median(e["drift"])), float(np.median(e["uv_err"]))))
    return stats


def test_tum_folder_3d_against_ground_truth(rgbd_scene, tmp_path):
    seq = rgbd_scene
    write_tum(tmp_path / "scene_tum", seq.rgb, seq.depth, seq.K, seq.fps, cam_from_world=seq.cam_from_world)
    out = tmp_path / "out"
    m = process_input(tmp_path / "scene_tum", out, "scene_tum", cfg24())
    assert m["status"] == "done" and m["n_chunks"] == 2 and m["n_triplets"] == m["n_3d"] == 8
    stats = check_chunks(seq, out, "scene_tum")
    print("per-triplet (median EPE m, drift m, uv px):", [tuple(round(x, 4) for x in s) for s in stats])
    d = json.loads((out / "scene_tum" / "scene_tum-0000-000000.json").read_text())
    assert d["depth"] == {"source": "sensor", "unit": "mm"} and d["pose"]["source"] == "sensor-pnp"


@pytest.mark.parametrize("color,depth_enc", [("raw", "16UC1"), ("jpeg", "32FC1")])
def test_mcap_3d_against_ground_truth(rgbd_scene, tmp_path, color, depth_enc):
    seq = rgbd_scene
    path = tmp_path / "rec.mcap"
    write_mcap(path, seq.rgb, seq.depth, seq.K, seq.fps, color=color, depth_encoding=depth_enc)
    out = tmp_path / "out"
    m = process_input(path, out, "rec", cfg24())
    assert m["n_3d"] == 8
    check_chunks(seq, out, "rec")


def test_stored_files_follow_the_contract(rgbd_scene, tmp_path):
    import cv2

    seq = rgbd_scene
    write_tum(tmp_path / "s", seq.rgb, seq.depth, seq.K, seq.fps)
    out = tmp_path / "out"
    process_input(tmp_path / "s", out, "s", cfg24())
    folder = out / "s"
    names = sorted(p.name for p in folder.iterdir())
    for key in triplet_files(out, "s"):
        for ext in ("rgb.jpg", "depth.png", "trace.npy", "valid.npy", "json"):
            assert f"{key}.{ext}" in names
    # chunk extras are fields of the chunk's first triplet: every file's key is a triplet key
    for k in ("0000-000000", "0001-000024"):
        for ext in ("start.jpg", "mid.jpg", "end.jpg", "chunk_raw.npz"):
            assert f"s-{k}.{ext}" in names
    keys = {n.split(".")[0] for n in names if n != "manifest.json"}
    assert keys == set(triplet_files(out, "s"))
    assert "manifest.json" in names and not any(n.startswith(".") for n in names)
    depth = cv2.imread(str(folder / "s-0001-000029.depth.png"), cv2.IMREAD_UNCHANGED)
    assert depth.dtype == np.uint16 and depth.shape == seq.depth.shape[1:]
    assert np.abs(depth / 1000.0 - seq.depth[29]).max() <= 0.0006  # millimetres, rounded: frame 29's own
    meta = json.loads((folder / "s-0001-000029.json").read_text())
    assert meta["raw"] == {"file": "s-0001-000024.chunk_raw.npz", "rows": [24, 43], "rows_3d": [24, 43]}
    raw = read_raw(folder, "s-0001-000029", meta)
    T = 19
    assert raw["frames"].tolist() == list(range(29, 48))
    assert raw["uv"].shape == (T, 400, 2) and raw["vis"].shape == (T, 400) and raw["uvz_ref"].shape == (T, 400, 3)
    assert np.allclose(raw["cam_from_ref"][0], np.eye(4), atol=1e-9)
    for field in ("video_id", "source", "chunk", "query", "frames", "ref_frame", "chunk_frames", "fps", "image_size",
                  "K", "mode", "scale", "depth", "pose", "tracker", "grid", "steps", "retime", "instructions",
                  "quality", "reason", "version", "contract"):
        assert field in meta
    assert meta["frames"] == [29, 48] and meta["ref_frame"] == 29 and meta["grid"] == [20, 20]
    assert meta["chunk"] == 1 and meta["chunk_frames"] == [24, 48] and meta["query"] == 1 and meta["contract"] == 3
    manifest = json.loads((folder / "manifest.json").read_text())
    assert manifest["status"] == "done" and manifest["config"]["chunk"]["window"] == 24 and manifest["contract"] == 3
    assert manifest["chunks"][1] == {"chunk": 1, "frames": [24, 48], "mode": "3d", "reason": None,
                                     "triplets": [f"s-0001-{f:06d}" for f in (24, 29, 34, 39)]}


def test_tum_with_a_separate_depth_camera(scene, rgbd_scene, tmp_path):
    """Depth from its own camera (narrower view, 2.5 cm to the right) is registered by the sidecar."""
    seq = rgbd_scene
    offset = (0.025, 0.0, 0.0)
    dcam = scene(width=320, height=240, n_frames=48, camera="orbit", object_motion=[(6, 20), (28, 42)], seed=3,
                 fov_deg=52.0, rig_offset=offset)
    for name in ("registered", "as_recorded"):
        write_tum(tmp_path / name, seq.rgb, dcam.depth, seq.K, seq.fps)
    color_from_depth = geo.se3(np.eye(3), np.array(offset))  # p_color = p_depth + offset
    (tmp_path / "registered" / "traceforge.json").write_text(json.dumps(
        {"depth_K": dcam.K.tolist(), "color_from_depth": color_from_depth.tolist()}))
    out = tmp_path / "out"
    m = process_input(tmp_path / "registered", out, "registered", cfg24())
    assert m["n_3d"] == 8
    epe = [s[0] for s in check_chunks(seq, out, "registered", depth_tol=0.003)]
    meta = json.loads((out / "registered" / "registered-0000-000000.json").read_text())
    assert np.allclose(meta["depth"]["registered_from"]["depth_K"], dcam.K)
    # The same recording with its depth taken as registered: every lift lands on a neighbouring surface.
    process_input(tmp_path / "as_recorded", out, "as_recorded", cfg24())
    raw = [float(np.median(trace_errors(seq, out / "as_recorded", k)["epe"])) for k in chunk_files(out, "as_recorded")]
    assert min(raw) > 3 * max(epe), (raw, epe)
    # The same sidecar keys beside an MCAP recording.
    write_mcap(tmp_path / "rec.mcap", seq.rgb, dcam.depth, seq.K, seq.fps)
    (tmp_path / "rec.json").write_text((tmp_path / "registered" / "traceforge.json").read_text())
    assert process_input(tmp_path / "rec.mcap", out, "rec", cfg24())["n_3d"] == 8
    check_chunks(seq, out, "rec", depth_tol=0.003)
