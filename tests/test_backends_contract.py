"""Every registered backend honours its interface on a synthetic clip with ground truth."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from traceforge import geometry as geo
from traceforge.config import Config
from traceforge.registry import CAMERAS, TRACKERS
from traceforge.types import Chunk, Clip, SourceInfo, Tracks


@pytest.fixture(scope="module")
def clip_and_seq(scene):
    seq = scene(width=320, height=240, n_frames=16, camera="orbit", object_motion=[(4, 12)], seed=11)
    clip = Clip(chunk=Chunk(0, 0, 16), frames=seq.rgb, depth=seq.depth, indices=np.arange(16), fps=seq.fps)
    return clip, seq


def _ready(entry):
    hint = entry.install_hint()
    if hint:
        pytest.skip(f"{entry.name} unavailable: {hint}")


@pytest.mark.parametrize("name", [e.name for e in TRACKERS.entries()])
def test_tracker_contract(name, clip_and_seq):
    entry = TRACKERS.get(name)
    _ready(entry)
    clip, seq = clip_and_seq
    q = geo.grid_points(320, 240, 20)
    try:
        tracks = TRACKERS.create(name, Config()).track(clip, q)
    except Exception as e:  # a learned tracker without weights must say which setting is missing
        if "WEIGHTS" in str(e) or "weights" in str(e):
            pytest.skip(str(e))
        raise
    assert isinstance(tracks, Tracks) and tracks.uv.shape == (16, 400, 2) and tracks.vis.shape == (16, 400)
    assert np.allclose(tracks.uv[0], q) and tracks.vis[0].all()
    # conf: (T, N) float in [0, 1], 0 wherever the point is not visible, 1 on the query row.
    assert tracks.conf.shape == (16, 400) and np.issubdtype(tracks.conf.dtype, np.floating)
    assert np.all((tracks.conf >= 0) & (tracks.conf <= 1)) and np.all(tracks.conf[~tracks.vis] == 0)
    assert np.allclose(tracks.conf[0], 1.0)
    gt = seq.ground_truth_tracks(q)
    both = tracks.vis & gt["vis"]
    assert both.mean() > 0.7
    assert np.median(np.linalg.norm(tracks.uv - gt["uv"], axis=-1)[both]) < 0.5


@pytest.mark.parametrize("name", [e.name for e in TRACKERS.entries()])
def test_tracker_stacked_query_frames(name, clip_and_seq):
    """(t, u, v) queries: one call tracks every query frame's grid from its own frame, over the whole clip."""
    entry = TRACKERS.get(name)
    _ready(entry)
    clip, seq = clip_and_seq
    g = geo.grid_points(320, 240, 20)
    starts = (0, 5, 10)
    q = np.concatenate([np.column_stack([np.full(len(g), t), g]) for t in starts])
    try:
        tracks = TRACKERS.create(name, Config()).track(clip, q)
    except Exception as e:
        if "WEIGHTS" in str(e) or "weights" in str(e):
            pytest.skip(str(e))
        raise
    assert tracks.uv.shape == (16, 1200, 2) and tracks.vis.shape == (16, 1200)
    for i, t in enumerate(starts):
        cols = slice(i * 400, (i + 1) * 400)
        assert np.isnan(tracks.uv[:t, cols]).all() and not tracks.vis[:t, cols].any()
        assert np.allclose(tracks.uv[t, cols], g) and tracks.vis[t, cols].all()
        gt = seq.ground_truth_tracks(g, ref=t)
        both = tracks.vis[t:, cols] & gt["vis"]
        assert both.mean() > 0.7
        assert np.median(np.linalg.norm(tracks.uv[t:, cols] - gt["uv"], axis=-1)[both]) < 0.5


@pytest.mark.parametrize("name", [e.name for e in CAMERAS.entries()])
def test_camera_backend_contract(name, clip_and_seq):
    clip, seq, cfg = _camera_ready(name, clip_and_seq)
    q = geo.grid_points(320, 240, 20)
    tracks = TRACKERS.create("lk", cfg).track(clip, q)
    cams = _estimate_or_skip(name, cfg, clip, tracks, seq.K)
    assert cams.cam_from_ref.shape == (16, 4, 4) and np.allclose(cams.cam_from_ref[0], np.eye(4), atol=1e-6)
    assert cams.scale in ("metric", "relative") and cams.K.shape == (3, 3)
    assert cams.depth is not None or cams.point_depth is not None
    gt = seq.ground_truth_tracks(q)["cam_from_ref"]
    rot, _ = geo.pose_errors(cams.cam_from_ref, gt)
    assert np.nanmedian(rot) < 0.5


@pytest.mark.parametrize("name", [e.name for e in CAMERAS.entries()])
def test_camera_backend_lifts_every_query_grid(name, clip_and_seq):
    """The stacked grids of query frames 0, 5, 10 through one estimate(): each query's points, lifted
    into its own frame's camera, match the ground truth (metric: median 1 cm; relative: after one
    scale for all queries, median 2 % of the depth)."""
    from traceforge.assemble import lift_stage
    from traceforge.triplets import slice_cameras, slice_tracks, stacked_queries

    clip, seq, cfg = _camera_ready(name, clip_and_seq)
    g = geo.grid_points(320, 240, 20)
    starts = [0, 5, 10]
    clip = dataclasses.replace(clip, queries=tuple(starts))
    tracks = TRACKERS.create("lk", cfg).track(clip, stacked_queries(g, starts))
    cams = _estimate_or_skip(name, cfg, clip, tracks, seq.K)
    if cams.point_depth is not None:
        assert cams.point_depth.shape == (16, 1200)
    lifted = []
    for i, t in enumerate(starts):
        tq, cq = slice_tracks(tracks, i, 400, t), slice_cameras(cams, i, 400, t)
        mode, uvz, valid, reason, _ = lift_stage(tq, cq, cfg)
        assert mode == "3d", (t, reason)
        gt = seq.ground_truth_tracks(g, ref=t)
        xyz = geo.lift(uvz[..., :2].astype(np.float64), uvz[..., 2].astype(np.float64), cams.K)
        v = valid & gt["vis"] & ~gt["moving"][None]
        lifted.append((xyz[v], gt["xyz_ref"][v]))
    if cams.scale == "metric":
        s = 1.0
    else:
        s = float(np.median(np.concatenate([b[:, 2] / a[:, 2] for a, b in lifted])))
    for t, (a, b) in zip(starts, lifted):
        err = np.linalg.norm(s * a - b, axis=-1)
        rel = err / b[:, 2]
        assert len(a) > 1000 and (np.median(err) <= 0.01 if cams.scale == "metric" else np.median(rel) <= 0.02), \
            (t, np.median(err), np.median(rel))


def _camera_ready(name, clip_and_seq):
    """(clip, seq, cfg) for a camera backend that can run on the synthetic RGB-D clip, else skip."""
    entry = CAMERAS.get(name)
    _ready(entry)
    clip, seq = clip_and_seq
    info = SourceInfo(path=seq_path(), kind="tum", fps=seq.fps, width=320, height=240, n_frames=16, K=seq.K,
                      has_depth=True)
    cfg = Config()
    if entry.cls.unsuitable(info, cfg):
        pytest.skip(f"{name}: {entry.cls.unsuitable(info, cfg)}")
    return clip, seq, cfg


def _estimate_or_skip(name, cfg, clip, tracks, K):
    """The backend's cameras (which must be ok); a learned backend without weights skips, naming them."""
    try:
        cams = CAMERAS.create(name, cfg).estimate(clip, tracks, K)
    except Exception as e:
        if "WEIGHTS" in str(e) or "weights" in str(e):
            pytest.skip(str(e))
        raise
    assert cams.ok, cams.reason
    return cams


def seq_path():
    from pathlib import Path

    return Path("synthetic")
