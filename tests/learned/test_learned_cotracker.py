"""CoTracker3 adapter with a ground-truth STAND-IN for the predictor (weights cannot be downloaded
here; see standins.py), and both learned backends through ``process_clip``."""

from __future__ import annotations

import numpy as np
import pytest

from traceforge import geometry as geo
from traceforge.camera.vggt import VGGTBackend
from traceforge.config import Config
from traceforge.learned import LearnedConfig
from traceforge.pipeline import StageTimer, process_clip
from traceforge.tracking.cotracker import CoTrackerBackend
from traceforge.types import Chunk, Clip, SourceInfo

from standins import CoTrackerStandIn, VGGTStandIn


def make_clip(seq, depth=None, start=0, end=None):
    end = len(seq) if end is None else end
    return Clip(chunk=Chunk(0, start, end), frames=seq.rgb[start:end],
                depth=None if depth is None else depth[start:end], indices=np.arange(start, end), fps=seq.fps)


@pytest.mark.parametrize("W,H", [(300, 170), (640, 360)])
def test_cotracker_tracks_match_ground_truth(scene, W, H):
    seq = scene(width=W, height=H, n_frames=16, camera="orbit", object_motion=[(4, 12)], seed=5)
    q = geo.grid_points(W, H, 20)
    tr = CoTrackerBackend(Config(), model=CoTrackerStandIn(seq, noise_px=0.2)).track(make_clip(seq), q)
    assert tr.tracker == "cotracker3" and tr.uv.shape == (16, 400, 2) and tr.vis.shape == (16, 400)
    assert np.array_equal(tr.uv[0], q) and tr.vis[0].all()
    # The upstream predictor's visibility is boolean: conf is 1.0 where visible and 0 elsewhere.
    assert tr.conf.shape == (16, 400) and np.array_equal(tr.conf, tr.vis.astype(np.float32))
    gt = seq.ground_truth_tracks(q)
    both = tr.vis & gt["vis"]
    assert both.mean() > 0.7 and (tr.vis == gt["vis"]).mean() > 0.95
    assert np.median(np.linalg.norm(tr.uv - gt["uv"], axis=-1)[both]) < 0.5


def test_cotracker_later_chunk(scene):
    seq = scene(width=320, height=240, n_frames=24, camera="orbit", object_motion=[(4, 12)], seed=6)
    q = geo.grid_points(320, 240, 20)
    tr = CoTrackerBackend(Config(), model=CoTrackerStandIn(seq)).track(make_clip(seq, start=8, end=24), q)
    gt = seq.ground_truth_tracks(q, ref=8, end=24)
    both = tr.vis & gt["vis"]
    assert np.median(np.linalg.norm(tr.uv - gt["uv"], axis=-1)[both]) < 1e-3


def test_cotracker_online_loop(scene):
    import torch

    seq = scene(width=320, height=240, n_frames=16, camera="orbit", object_motion=[(4, 12)], seed=5)
    stand = CoTrackerStandIn(seq)
    calls = []

    class Online(torch.nn.Module):
        online = True
        step = 4

        def __init__(self):
            super().__init__()

        def forward(self, video_chunk, is_first_step=False, queries=None):
            """Emulates the online predictor: returns tracks of every frame seen so far."""
            calls.append((is_first_step, video_chunk.shape[1]))
            if is_first_step:
                self.q, self.video = queries, []
                return None, None
            self.video.append(video_chunk)
            # frames seen so far: the first chunk plus step new frames per later chunk
            n = 2 * self.step + (len(self.video) - 1) * self.step
            vid = torch.cat([self.video[0]] + [v[:, self.step:] for v in self.video[1:]], 1)[:, :n]
            return stand(vid, queries=self.q)

    q = geo.grid_points(320, 240, 20)
    tr = CoTrackerBackend(Config(), model=Online()).track(make_clip(seq), q)
    assert calls[0] == (True, 8) and all(n <= 8 for _, n in calls[1:])
    gt = seq.ground_truth_tracks(q)
    both = tr.vis & gt["vis"]
    assert both.mean() > 0.7 and np.median(np.linalg.norm(tr.uv - gt["uv"], axis=-1)[both]) < 1e-3


@pytest.mark.parametrize("W,H,with_depth", [(320, 240, True), (300, 170, False)])
def test_process_clip_with_learned_backends(scene, W, H, with_depth):
    """The sensor path's error bars: median 3D EPE <= 1 cm (metric, or after one scale for relative),
    median 2D error <= 1 px."""
    seq = scene(width=W, height=H, n_frames=24, camera="orbit", object_motion=[(6, 18)], seed=3)
    cfg = Config()
    clip = make_clip(seq, depth=seq.depth if with_depth else None)
    info = SourceInfo(path=__import__("pathlib").Path("synthetic"), kind="tum" if with_depth else "video",
                      fps=seq.fps, width=W, height=H, n_frames=24, K=seq.K if with_depth else None,
                      has_depth=with_depth)
    lc = LearnedConfig(window=12, overlap=4)
    tracker = CoTrackerBackend(cfg, model=CoTrackerStandIn(seq, noise_px=0.1), learned=lc)
    camera = VGGTBackend(cfg, model=VGGTStandIn(seq), learned=lc)
    results = process_clip(clip, info, cfg, tracker, camera, None, StageTimer())
    assert [r.ref_frame for r in results] == [0, 5, 10, 15]  # 20 leaves 4 frames < query_min_frames
    q = geo.grid_points(W, H, cfg.track.grid)
    scale = None
    for res in results:  # every triplet against the ground truth of its own reference frame
        m, f = res.meta, res.ref_frame
        assert res.mode == "3d", m["reason"]
        assert m["scale"] == ("metric" if with_depth else "relative") and m["tracker"] == "cotracker3"
        assert m["pose"]["source"] == "vggt" and m["frames"] == [f, 24]
        raw = res.raw
        gt = seq.ground_truth_tracks(q, ref=f)
        uv_err = np.linalg.norm(raw["uv"] - gt["uv"], axis=-1)[raw["vis"] & gt["vis"]]
        assert np.median(uv_err) <= 1.0
        K = np.array(m["K"])
        valid = raw["vis"] & gt["vis"] & np.all(np.isfinite(raw["uvz_ref"]), -1)
        xyz = geo.lift(raw["uvz_ref"][..., :2].astype(np.float64), raw["uvz_ref"][..., 2], K)[valid]
        ref = gt["xyz_ref"][valid]
        if scale is None:  # one scale for the whole chunk (relative), fitted on its first triplet
            scale = 1.0 if with_depth else float((xyz * ref).sum() / (xyz * xyz).sum())
        epe = np.linalg.norm(scale * xyz - ref, axis=-1)
        assert valid.mean() > 0.5 and np.median(epe) <= 0.01, (f, np.median(epe))
        rot, tr = geo.pose_errors(_scaled(raw["cam_from_ref"], scale), gt["cam_from_ref"])
        assert np.median(rot) < 0.2 and np.median(tr) < 0.005


def _scaled(T, s):
    T = T.copy()
    T[:, :3, 3] *= s
    return T


def test_cotracker_stacked_query_frames(scene):
    """(t, u, v) queries: each grid tracked from its own frame; nothing before it (upstream's backward
    tracks are dropped)."""
    seq = scene(width=320, height=240, n_frames=16, camera="orbit", object_motion=[(4, 12)], seed=5)
    g = geo.grid_points(320, 240, 20)
    starts = (0, 5, 10)
    q = np.concatenate([np.column_stack([np.full(len(g), t), g]) for t in starts])
    tr = CoTrackerBackend(Config(), model=CoTrackerStandIn(seq)).track(make_clip(seq), q)
    assert tr.uv.shape == (16, 1200, 2) and tr.vis.shape == (16, 1200)
    for i, t in enumerate(starts):
        cols = slice(i * 400, (i + 1) * 400)
        assert np.isnan(tr.uv[:t, cols]).all() and not tr.vis[:t, cols].any()
        assert np.array_equal(tr.uv[t, cols], g) and tr.vis[t, cols].all()
        gt = seq.ground_truth_tracks(g, ref=t)
        both = tr.vis[t:, cols] & gt["vis"]
        assert both.mean() > 0.7
        assert np.median(np.linalg.norm(tr.uv[t:, cols] - gt["uv"], axis=-1)[both]) < 1e-3
