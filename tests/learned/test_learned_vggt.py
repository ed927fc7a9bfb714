"""VGGT adapter against the synthetic scene, with a ground-truth STAND-IN for the network
(real weights cannot be downloaded here; see standins.py)."""

from __future__ import annotations

import numpy as np
import pytest

from traceforge import geometry as geo
from traceforge.camera.vggt import (VGGTBackend, decode_pose_encoding, encode_pose, metric_align, plan_windows,
                                    resize_geometry, to_video)
from traceforge.geometry import matrix_to_quat, quat_to_matrix
from traceforge.config import Config
from traceforge.learned import LearnedConfig
from traceforge.lift import point_depth, to_reference
from traceforge.types import Chunk, Clip, Tracks

from standins import VGGTStandIn


def make_clip(seq, depth=None):
    T = len(seq)
    return Clip(chunk=Chunk(0, 0, T), frames=seq.rgb, depth=depth, indices=np.arange(T), fps=seq.fps)


def run(seq, depth=None, **kw):
    stand = kw.pop("standin", None) or VGGTStandIn(seq)
    lc = LearnedConfig(**{"window": 48, "overlap": 8, **kw})
    be = VGGTBackend(Config(), model=stand, learned=lc)
    W, H = seq.rgb.shape[2], seq.rgb.shape[1]
    q = geo.grid_points(W, H, 20)
    gt = seq.ground_truth_tracks(q)
    tracks = Tracks(uv=gt["uv"].astype(np.float32), vis=gt["vis"], tracker="gt")
    cams = be.estimate(make_clip(seq, depth), tracks, None)
    return cams, tracks, gt, stand


def lifted_epe(cams, tracks, gt, fit_scale: bool):
    c = Config().camera
    z = point_depth(tracks, cams, c.depth_edge_tol, 1e-3, 1e3)
    uvz, valid = to_reference(tracks, z, cams)
    xyz = geo.lift(uvz[..., :2].astype(np.float64), uvz[..., 2].astype(np.float64), cams.K)
    m = valid & gt["vis"]
    a, b = xyz[m], gt["xyz_ref"][m]
    s = float((a * b).sum() / (a * a).sum()) if fit_scale else 1.0
    uv_err = np.linalg.norm(uvz[..., :2] - geo.project(gt["xyz_ref"], cams.K)[..., :2], axis=-1)[m]
    return np.linalg.norm(s * a - b, axis=-1), s, m, uv_err


# ----------------------------------------------------------------------------------- unit pieces
def test_pose_encoding_matches_upstream_layout():
    rng = np.random.default_rng(0)
    q = rng.normal(size=(2, 5, 4))
    q /= np.linalg.norm(q, axis=-1, keepdims=True)
    R = quat_to_matrix(q)
    assert np.allclose(R @ np.swapaxes(R, -1, -2), np.eye(3), atol=1e-9)
    q2 = matrix_to_quat(R)
    assert np.allclose(quat_to_matrix(q2), R, atol=1e-9) and np.all(q2[..., 3] >= 0)
    # scalar-last (x, y, z, w): 90 degrees about z
    Rz = np.array([[0.0, -1, 0], [1, 0, 0], [0, 0, 1]])
    assert np.allclose(matrix_to_quat(Rz), [0, 0, np.sqrt(0.5), np.sqrt(0.5)])
    ext = np.concatenate([R, rng.normal(size=(2, 5, 3, 1))], -1)
    hw = (294, 518)
    K = np.zeros((2, 5, 3, 3))
    K[..., 0, 0], K[..., 1, 1], K[..., 0, 2], K[..., 1, 2], K[..., 2, 2] = 400, 410, 259, 147, 1
    pe = encode_pose(ext, K, hw)
    assert pe.shape == (2, 5, 9)
    ext2, K2 = decode_pose_encoding(pe, hw)
    assert np.allclose(ext2, ext, atol=1e-5) and np.allclose(K2, K, atol=1e-3)


@pytest.mark.parametrize("W,H,new_h,top", [(300, 170, 294, 0), (640, 360, 294, 0), (240, 320, 686, 84), (518, 518, 518, 0)])
def test_resize_geometry_is_upstream_crop_mode(W, H, new_h, top):
    g = resize_geometry(W, H)
    assert g["new_w"] == 518 and g["new_h"] == new_h and g["top"] == top and g["out_h"] % 14 == 0
    # pixel-centre mapping: the image's corner pixels' outer edges map to the resized image's edges
    A = g["A"]
    assert np.isclose(A[0, 0] * -0.5 + A[0, 2], -0.5) and np.isclose(A[0, 0] * (W - 0.5) + A[0, 2], 517.5)
    d = np.random.default_rng(1).uniform(1, 2, (1, g["out_h"], 518)).astype(np.float32)
    back = to_video(d, W, H)
    assert back.shape == (1, H, W)
    if top:
        assert (back[0, 0] == 0).all() and (back[0, H // 2] > 0).all()


def test_plan_windows():
    assert plan_windows(10, 16, 4) == [(0, 10)]
    w = plan_windows(40, 16, 4)
    assert w[0] == (0, 16) and w[-1][1] == 40 and all(b - a == 16 for a, b in w)
    assert all(w[i][1] - w[i + 1][0] >= 4 for i in range(len(w) - 1))


# --------------------------------------------------------------------------------- whole adapter
@pytest.mark.parametrize("W,H", [(300, 170), (640, 360), (240, 320)])
def test_relative_traces_at_any_resolution(scene, W, H):
    seq = scene(width=W, height=H, n_frames=16, camera="orbit", object_motion=[(4, 12)], seed=5)
    cams, tracks, gt, _ = run(seq)
    assert cams.ok and cams.scale == "relative" and cams.pose_source == "vggt"
    assert cams.depth.shape == (16, H, W) and np.allclose(cams.cam_from_ref[0], np.eye(4))
    # intrinsics map back to the video exactly (focal from the FoV, principal point at the image centre)
    assert np.allclose(cams.K, seq.K, rtol=1e-5, atol=1e-3), (cams.K, seq.K)
    epe, s, m, uv_err = lifted_epe(cams, tracks, gt, fit_scale=True)
    assert m.mean() > 0.5
    assert np.median(epe) <= 0.01, np.median(epe)
    assert np.median(uv_err) <= 1.0
    gt_cam = gt["cam_from_ref"].copy()
    est = cams.cam_from_ref.copy()
    est[:, :3, 3] *= s
    rot, tr = geo.pose_errors(est, gt_cam)
    assert np.median(rot) < 0.1 and np.median(tr) < 0.005


def test_windowed_long_chunk_is_continuous(scene):
    seq = scene(width=320, height=240, n_frames=40, camera="orbit", object_motion=[(10, 30)], seed=7)
    stand = VGGTStandIn(seq)
    cams, tracks, gt, _ = run(seq, standin=stand, window=16, overlap=4)
    assert len(stand.calls) == 3 and cams.quality["vggt_windows"] == 3
    assert [c[0] for c in stand.calls] == [0, 12, 24]  # each window normalised on its own first frame
    epe, s, m, uv_err = lifted_epe(cams, tracks, gt, fit_scale=True)
    assert np.median(epe) <= 0.01 and np.median(uv_err) <= 1.0
    est = cams.cam_from_ref.copy()
    est[:, :3, 3] *= s
    rot, tr = geo.pose_errors(est, gt["cam_from_ref"])
    assert rot.max() < 0.2 and tr.max() < 0.005, (rot.max(), tr.max())
    # no jump at the joins: per-frame motion matches the ground truth's
    step_est = np.linalg.norm(np.diff(geo.camera_centres(est), axis=0), axis=1)
    step_gt = np.linalg.norm(np.diff(geo.camera_centres(gt["cam_from_ref"]), axis=0), axis=1)
    assert np.max(np.abs(step_est - step_gt)) < 0.002


def test_metric_traces_with_sensor_depth(scene):
    seq = scene(width=320, height=240, n_frames=16, camera="orbit", object_motion=[(4, 12)], seed=11)
    cams, tracks, gt, _ = run(seq, depth=seq.depth, window=8, overlap=3)
    assert cams.ok and cams.scale == "metric" and cams.depth_source == "vggt+sensor-scale"
    epe, s, m, uv_err = lifted_epe(cams, tracks, gt, fit_scale=False)
    assert np.median(epe) <= 0.01 and np.median(uv_err) <= 1.0
    rot, tr = geo.pose_errors(cams.cam_from_ref, gt["cam_from_ref"])
    assert np.median(rot) < 0.1 and np.median(tr) < 0.005


def test_metric_alignment_removes_a_smooth_scale_field(scene):
    seq = scene(width=320, height=240, n_frames=8, camera="orbit", object_motion=[], seed=2)
    field = lambda x, W: 1.5 + 0.3 * np.sin(x / W * np.pi)
    sensor = seq.depth.copy()
    sensor[:, 60:120, 100:180] = 0  # a hole in the sensor depth: filled by the normalized convolution
    stand = VGGTStandIn(seq, depth_factor=field, normalise=False, pose_factor=1.7)
    cams, *_ = run(seq, depth=sensor, standin=stand)
    assert cams.scale == "metric"
    rel = np.abs(cams.depth - seq.depth) / seq.depth
    assert np.median(rel) <= 0.01, np.median(rel)
    assert np.median(rel[:, 60:120, 100:180]) <= 0.02
    # without alignment the error would be tens of percent
    raw = field(np.arange(320)[None, None], 320)
    assert np.median(np.abs(raw - 1)) > 0.4


def test_metric_alignment_falls_back_to_global_ratio_when_sensor_is_sparse():
    rng = np.random.default_rng(0)
    true = rng.uniform(1, 3, (3, 60, 80)).astype(np.float32)
    pred = true / 2.5
    sensor = np.zeros_like(true)
    mask = rng.random(true.shape) < 0.01
    sensor[mask] = true[mask]
    out, s, st = metric_align(pred, sensor, 10.0)
    assert np.isclose(s, 2.5, rtol=1e-5) and st["metric_sparse_frames"] == 3
    assert np.allclose(out, true, rtol=1e-4)


def test_low_confidence_depth_is_invalid(scene):
    seq = scene(width=320, height=240, n_frames=6, camera="orbit", object_motion=[], seed=4)
    stand = VGGTStandIn(seq, low_conf=(200, 20, 80, 60))
    cams, *_ = run(seq, standin=stand, conf_threshold=1.5)
    assert (cams.depth[:, 30:70, 210:270] == 0).all()
    assert (cams.depth[:, 150:200, 20:100] > 0).all()
    assert cams.quality["vggt_conf_valid_frac"] < 1.0
