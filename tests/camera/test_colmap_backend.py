"""COLMAP (pycolmap) RGB-only backend against the synthetic scene's ground truth."""

from __future__ import annotations

import json

import numpy as np
import pytest

pytest.importorskip("pycolmap")

from traceforge import geometry as geo  # noqa: E402
from traceforge.camera.colmap import ColmapBackend  # noqa: E402
from traceforge.config import Config  # noqa: E402
from traceforge.tracking.lk import LKTracker  # noqa: E402
from traceforge.types import Chunk, Clip  # noqa: E402


def run_backend(seq, K):
    T = len(seq)
    cfg = Config()
    clip = Clip(chunk=Chunk(0, 0, T), frames=seq.rgb, depth=None, indices=np.arange(T), fps=seq.fps)
    q = geo.grid_points(seq.rgb.shape[2], seq.rgb.shape[1], 20)
    tracks = LKTracker(cfg).track(clip, q)
    return ColmapBackend(cfg).estimate(clip, tracks, K), tracks, q


def errors(seq, cams, tracks, q):
    T = len(seq)
    gt = seq.ground_truth_tracks(q, 0, T)
    P, G = cams.cam_from_ref, gt["cam_from_ref"]
    ce, cg = geo.camera_centres(P), geo.camera_centres(G)
    s, R, t = geo.umeyama(ce, cg)
    path = np.linalg.norm(np.diff(cg, axis=0), axis=1).sum()
    centre = float(np.linalg.norm(s * ce @ R.T + t - cg, axis=1).max() / path)
    rot, _ = geo.pose_errors(P, G)
    xyz = geo.lift(tracks.uv.astype(float), cams.point_depth, cams.K)
    pref = geo.transform(geo.invert(P)[:, None], xyz)
    v = np.isfinite(pref[..., 0]) & gt["vis"] & tracks.vis
    sc = np.median(gt["xyz_ref"][..., 2][v] / pref[..., 2][v])  # the one scale factor
    rel = np.linalg.norm(pref * sc - gt["xyz_ref"], axis=-1) / gt["xyz_ref"][..., 2]
    mv = gt["moving"][None]
    return {"centre": centre, "rot": float(np.median(rot)), "rot_max": float(rot.max()),
            "static": float(np.median(rel[v & ~mv])), "moving": float(np.median(rel[v & mv])),
            "moving_n": int((v & mv).sum())}


@pytest.fixture(scope="module")
def orbit(scene):
    return scene(width=320, height=240, n_frames=48, camera="orbit", object_motion=[(6, 20), (28, 42)], seed=3)


def test_orbit_with_given_K(orbit):
    cams, tracks, q = run_backend(orbit, orbit.K)
    assert cams.ok, cams.reason
    assert cams.scale == "relative" and cams.cam_from_ref.shape == (48, 4, 4)
    assert np.allclose(cams.cam_from_ref[0], np.eye(4))
    assert cams.depth.shape == (48, 240, 320) and (cams.depth[0] > 0).mean() > 0.5
    for k in ("registered_frac", "ba_reproj_px", "parallax_deg", "dense_fill"):
        assert k in cams.quality
    e = errors(orbit, cams, tracks, q)
    print(e)
    assert e["centre"] <= 0.005, e
    assert e["rot_max"] <= 0.5, e
    assert e["static"] <= 0.02, e
    assert e["moving_n"] > 100 and e["moving"] <= 0.05, e


def test_orbit_self_calibrated(orbit):
    cams, tracks, q = run_backend(orbit, None)
    assert cams.ok, cams.reason
    assert cams.quality["focal_source"] == "self-calibrated"
    e = errors(orbit, cams, tracks, q)
    print(e, cams.K[0, 0], orbit.K[0, 0])
    # Measured: focal within 0.1 %, centre 0.29 %, rotation max 0.16 deg, static 1.0 %, moving 3.2 %.
    assert abs(cams.K[0, 0] / orbit.K[0, 0] - 1) < 0.05
    assert e["centre"] <= 0.005 and e["rot_max"] <= 0.5, e
    assert e["static"] <= 0.02 and e["moving"] <= 0.05, e


@pytest.mark.parametrize("kw,word", [
    (dict(camera="static"), "parallax"),
    (dict(camera="rotate"), "parallax"),
    (dict(camera="orbit", blank=True), "feature|parallax"),
])
def test_bad_input_gives_clear_reason(scene, kw, word):
    seq = scene(width=320, height=240, n_frames=40, object_motion=[(5, 30)], seed=4, **kw)
    cams, _, _ = run_backend(seq, None)
    assert not cams.ok and any(w in cams.reason for w in word.split("|")), cams.reason


def test_three_frames(orbit):
    cams, _, _ = run_backend(orbit.slice(0, 3), orbit.K)
    assert not cams.ok and "too few frames" in cams.reason


def test_pipeline_video_with_sidecar_K(orbit, tmp_path, capfd):
    """RGB only, one 48-frame chunk at query stride 5: nine triplets, each 3D in its own reference
    frame, all in ONE relative scale (one factor maps every triplet's depths to metres)."""
    import cv2

    from traceforge.pipeline import process_input
    from traceforge.synthetic.writers import write_video

    from scenetools import trace_errors, triplet_files

    write_video(tmp_path / "clip.mp4", orbit.rgb, orbit.fps)
    K = orbit.K
    (tmp_path / "clip.json").write_text(json.dumps({"fx": K[0, 0], "fy": K[1, 1], "cx": K[0, 2], "cy": K[1, 2]}))
    cfg = Config()
    cfg.pose = "colmap"
    cfg.chunk.method = "fixed"
    cfg.chunk.window = 48
    folder = tmp_path / "out" / "clip"
    m = process_input(tmp_path / "clip.mp4", tmp_path / "out", "clip", cfg)
    # COLMAP's own INFO lines would land in the middle of the progress display.
    err = capfd.readouterr().err
    assert "bundle_adjustment.cc" not in err and "Global bundle adjustment" not in err, err[:500]
    refs = list(range(0, 41, 5))  # 45 leaves 3 frames (< query_min_frames 8)
    assert triplet_files(tmp_path / "out", "clip") == [f"clip-0000-{f:06d}" for f in refs]
    assert m["n_3d"] == 9, [t["reason"] for t in m["triplets"]]
    scales, per = [], []
    for f in refs:
        e = trace_errors(orbit, folder, f"clip-0000-{f:06d}")
        meta = e["meta"]
        assert meta["ref_frame"] == f and meta["scale"] == "relative" and meta["pose"]["source"] == "colmap-sfm"
        rot, _ = geo.pose_errors(e["cam_from_ref"], e["gt_cam"])
        assert np.median(rot) <= 0.5
        raw, gt, v = e["raw"], e["gt"], e["valid"]
        xyz = geo.lift(raw["uvz_ref"][..., :2].astype(np.float64), raw["uvz_ref"][..., 2], np.array(meta["K"]))
        scales.append(float(np.median(gt["xyz_ref"][..., 2][v] / xyz[..., 2][v])))
        per.append((xyz, gt, v))
        # its depth.png is frame f's own plane-sweep depth: right up to the one scale
        d = cv2.imread(str(folder / f"clip-0000-{f:06d}.depth.png"), cv2.IMREAD_UNCHANGED) / 1000.0
        ok = d > 0
        assert ok.mean() > 0.5
        per[-1] += (np.median(np.abs(d[ok] * scales[0] - orbit.depth[f][ok]) / orbit.depth[f][ok]),)
    s = float(np.median(scales))
    print("per-triplet scale / chunk scale:", np.round(np.array(scales) / s, 4))
    assert np.allclose(scales, s, rtol=0.02), scales  # one relative scale for the chunk
    later_moving = []
    for f, (xyz, gt, v, depth_rel) in zip(refs, per):
        rel = np.linalg.norm(s * xyz - gt["xyz_ref"], axis=-1) / gt["xyz_ref"][..., 2]
        static, moving = v & ~gt["moving"][None], v & gt["moving"][None]
        mov = float(np.median(rel[moving])) if moving.sum() else np.nan
        print(f"ref {f}: static rel. error {np.median(rel[static]):.4f}, moving {mov:.4f} ({moving.sum()} "
              f"point-steps), depth.png rel. error {depth_rel:.4f}")
        assert np.median(rel[static]) <= 0.02 and depth_rel <= 0.03, (f, np.median(rel[static]), depth_rel)
        if f > 0:
            later_moving.append(rel[moving])
    # The moving box's points in the later triplets (each query grid its own moving cluster): the
    # depth they claim, pooled. Measured 0.021 over 891 point-steps; with the moving model on the first
    # grid only 0.091 over 474 (the box points that pass the static test); with a 2 deg prefix for
    # the later grids (colmap.LATER_PREFIX_DEG) 0.14 over 1358.
    pooled = np.concatenate(later_moving)
    print(f"later triplets' moving points: median rel. error {np.median(pooled):.4f} over {len(pooled)} point-steps")
    assert len(pooled) >= 500 and np.median(pooled) <= 0.06


def test_auto_picks_colmap_for_rgb():
    from pathlib import Path

    from traceforge.camera import pick_camera
    from traceforge.types import SourceInfo

    info = SourceInfo(path=Path("x.mp4"), kind="video", fps=30, width=320, height=240)
    cam, why = pick_camera(Config(), info)
    assert cam is not None and cam.name == "colmap", why


def test_an_unexpected_crash_is_loud_and_marked(caplog, monkeypatch, scene):
    """A bug inside the backend (here an injected fault in the reconstruction step) is logged at WARNING
    with its traceback and recorded in the chunk's quality, not passed off as an honest 2D reason."""
    import logging

    from traceforge.camera import _sfm

    def fault(*a, **k):
        raise RuntimeError("injected fault")

    monkeypatch.setattr(_sfm, "reconstruct", fault)
    seq = scene(width=160, height=120, n_frames=12, camera="orbit", seed=4)
    with caplog.at_level(logging.WARNING, logger="traceforge"):
        cams, _, _ = run_backend(seq, seq.K)
    assert not cams.ok and cams.reason == "structure from motion crashed (RuntimeError: injected fault)"
    assert cams.quality["backend_error"] == "RuntimeError: injected fault"
    rec = [r for r in caplog.records if "colmap backend crashed on frames 0-12" in r.getMessage()]
    assert rec and rec[0].levelno == logging.WARNING and rec[0].exc_info is not None


def test_context_frames_make_a_slow_chunk_3d(scene, tmp_path):
    """8-frame chunks of the orbit (4.0-4.2 cm of camera travel at about 1 m): with the 16 frames after
    each chunk in its reconstruction, every chunk is 3D within the pipeline's bounds (rotation median
    <= 0.5 deg, static points' median 3D error <= 2 % of depth after one scale); alone, the slow ones
    are 2D for lack of parallax."""
    from traceforge.pipeline import process_input
    from traceforge.synthetic.writers import write_video

    from scenetools import trace_errors, triplet_files

    seq = scene(width=320, height=240, n_frames=96, camera="orbit", object_motion=[(6, 20)], seed=3)
    centres = geo.camera_centres(seq.cam_from_world)
    write_video(tmp_path / "o.mp4", seq.rgb, seq.fps)
    K = seq.K
    (tmp_path / "o.json").write_text(json.dumps({"fx": K[0, 0], "fy": K[1, 1], "cx": K[0, 2], "cy": K[1, 2]}))
    modes = {}
    for context in (16, 0):
        cfg = Config()
        cfg.pose, cfg.chunk.method, cfg.chunk.window, cfg.chunk.query_stride = "colmap", "fixed", 8, 0
        cfg.chunk.context_frames = context
        process_input(tmp_path / "o.mp4", tmp_path / f"out{context}", "o", cfg)
        modes[context] = {}
        for key in triplet_files(tmp_path / f"out{context}", "o"):
            e = trace_errors(seq, tmp_path / f"out{context}" / "o", key)
            a, b = e["meta"]["frames"]
            assert np.linalg.norm(centres[b - 1] - centres[a]) >= 0.04
            modes[context][a] = e["meta"]["mode"]
            if context and a + 8 + 16 <= 96:  # chunks with their full context
                assert e["meta"]["mode"] == "3d", (key, e["meta"]["reason"])
                rot, _ = geo.pose_errors(e["cam_from_ref"], e["gt_cam"])
                raw, gt, v = e["raw"], e["gt"], e["valid"]
                xyz = geo.lift(raw["uvz_ref"][..., :2].astype(np.float64), raw["uvz_ref"][..., 2],
                               np.array(e["meta"]["K"]))
                s = float(np.median(gt["xyz_ref"][..., 2][v] / xyz[..., 2][v]))
                static = v & ~gt["moving"][None]
                rel = np.linalg.norm(s * xyz - gt["xyz_ref"], axis=-1)[static] / gt["xyz_ref"][..., 2][static]
                assert np.median(rot) <= 0.5 and np.median(rel) <= 0.02, (key, np.median(rot), np.median(rel))
    assert sum(m == "2d" for m in modes[0].values()) >= 3, modes[0]  # without context: the slow ones are 2D
