"""How a chunk's grids are tracked over its frames (:mod:`traceforge.tracking.schedule`): a bounded
horizon keeps a long chunk's cost linear in its length, and a tracking rate fills the frames
between tracked ones, both against the synthetic scene's exact tracks."""

from __future__ import annotations

import numpy as np
import pytest

from traceforge import geometry as geo
from traceforge.config import Config
from traceforge.registry import TRACKERS
from traceforge.tracking.schedule import adaptive_frames, motion_px, track_chunk, traced_part, tracked_frames, windows
from traceforge.types import Chunk, Clip

W, H = 320, 240


class Counting:
    """The real tracker, counting the point-frames it is asked to track (its cost)."""

    def __init__(self, name: str, cfg: Config):
        self.inner, self.point_frames, self.calls = TRACKERS.create(name, cfg), 0, 0

    def track(self, clip, queries):
        T = len(clip.frames)
        self.point_frames += int(np.sum(T - np.asarray(queries)[:, 0]))
        self.calls += 1
        return self.inner.track(clip, queries)


def assert_filled_near_tracked(tr, gt: dict, seen: np.ndarray, grid: np.ndarray, agree: float) -> None:
    """Against the exact tracks ``gt``: the frames filled in between (not in ``seen``) within a
    fraction of a pixel of the tracked ones' error, visibility agreeing at ``agree``, and the query
    row exactly the grid."""
    T = len(tr.uv)
    err = np.linalg.norm(np.nan_to_num(tr.uv, nan=1e6) - gt["uv"], axis=-1)
    both = tr.vis & gt["vis"]
    filled = np.setdiff1d(np.arange(T), seen)
    e_fill, e_track = np.median(err[filled][both[filled]]), np.median(err[seen][both[seen]])
    assert e_fill <= 0.5 and e_fill <= e_track + 0.25, (e_fill, e_track)
    assert (tr.vis == gt["vis"]).mean() >= agree
    assert np.array_equal(tr.uv[0], grid.astype(np.float32)) and tr.vis[0].all()


def test_windows_cover_each_query_once_to_its_horizon():
    for T, stride, h in ((300, 5, 128), (48, 5, 128), (1000, 5, 64), (97, 1, 10)):
        qf = list(range(0, T - 8, stride))
        ws = windows(qf, T, h)
        seen = [i for _, _, qs in ws for i in qs]
        assert seen == list(range(len(qf)))  # each query in exactly one window, in order
        for a, b, qs in ws:
            assert all(a <= qf[i] and b >= min(T, qf[i] + h) for i in qs)
        per_frame = np.zeros(T, int)
        for a, b, _ in ws:
            per_frame[a:b] += 1
        assert per_frame.max() <= 3
    assert windows([0, 5, 10], 48, 128) == [(0, 48, [0, 1, 2])]  # no longer than the horizon: as before
    assert windows([0, 5, 10], 48, 0) == [(0, 48, [0, 1, 2])]


def test_a_long_chunk_costs_in_proportion_to_its_length(scene):
    """One long event (a given segment of 60 and of 120 frames, a grid every 5 frames): with the
    horizon at 16 frames the tracker's point-frames grow about 2x with the chunk (measured 2.15x;
    tracked to the chunk's end they grow 3.9x), and each grid's trace stops at its horizon."""
    seq = scene(width=W // 2, height=H // 2, n_frames=120, camera="orbit", object_motion=[(10, 110)], seed=5)
    g = geo.grid_points(W // 2, H // 2, 20)
    cost, unbounded, h = {}, {}, 16
    for L in (60, 120):
        clip = Clip(chunk=Chunk(0, 0, L), frames=seq.rgb[:L], depth=None, indices=np.arange(L), fps=seq.fps)
        qf = list(range(0, L - 8, 5))
        cfg = Config()
        cfg.chunk.horizon = h
        t = Counting("lk", cfg)
        tr = track_chunk(t, clip, g, qf, cfg)
        cost[L], unbounded[L] = t.point_frames, 400 * sum(L - f for f in qf)
        for i in (0, 3, len(qf) - 1):
            f, cols = qf[i], slice(i * 400, (i + 1) * 400)
            assert not tr.vis[f + h:, cols].any() and np.isnan(tr.uv[f + h:, cols]).all()
            assert not tr.vis[:f, cols].any() and tr.vis[f, cols].all()
            assert tr.vis[f:f + h, cols].mean() > 0.5
    assert cost[120] / cost[60] <= 2.2, cost  # measured 2.15 (the first and last windows are shorter)
    assert unbounded[120] / unbounded[60] >= 3.5, unbounded  # what the horizon saves


def test_tracking_rate_fills_the_frames_between(scene):
    """A 30 fps chunk tracked at 15 fps: every second frame and the query frames are tracked, the
    rest are the straight line between them; against the exact tracks the filled frames stay
    within a fraction of a pixel of the tracked ones' error (measured median 0.042 px against 0.044;
    visibility agrees at 0.955, a filled frame taking the nearer tracked one's)."""
    T = 48
    seq = scene(width=W, height=H, n_frames=T, camera="orbit", object_motion=[(6, 20), (28, 42)], seed=3)
    assert seq.fps == 30
    g = geo.grid_points(W, H, 20)
    clip = Clip(chunk=Chunk(0, 0, T), frames=seq.rgb, depth=None, indices=np.arange(T), fps=seq.fps)
    frames = tracked_frames(T, 30.0, 15.0, np.array([0, 5]))
    assert list(frames[:5]) == [0, 2, 4, 5, 6] and frames[-1] == T - 1
    assert len(tracked_frames(T, 30.0, 0.0, np.array([0]))) == T
    cfg = Config()
    cfg.track.max_fps = 15.0
    t = Counting("flowlk", cfg)
    tr = track_chunk(t, clip, g, [0], cfg)
    seen = tracked_frames(T, 30.0, 15.0, np.array([0]))
    assert t.point_frames == 400 * len(seen)
    assert_filled_near_tracked(tr, seq.ground_truth_tracks(g), seen, g, agree=0.9)


def test_adaptive_rate_skips_where_the_image_barely_moves(scene):
    """``track.step_px``: the synthetic orbit's slow start and end are tracked every few frames, its
    fast middle (the pole, 15-18 px a frame) at every frame; the query frames always. Against the
    exact tracks the filled frames stay within a fraction of a pixel of the tracked ones (measured
    median 0.085 px against 0.073; at every frame 0.05 and 0.07), and visibility agrees at 0.960
    (0.958 at every frame). 31 of the 48 frames are tracked."""
    T = 48
    seq = scene(width=W, height=H, n_frames=T, camera="orbit", object_motion=[(4, 40)], turn_deg=30.0,
                plain=True, occluder=(8, 40), seed=7)
    m = motion_px(seq.rgb, 640)
    assert m[0] == 0 and m[14:32].min() > 12 and m[1:10].max() < 4  # the pole crosses in the middle
    frames = adaptive_frames(m, np.array([0, 20]), 12.0, 5)
    steps = np.diff(frames)
    assert frames[0] == 0 and frames[-1] == T - 1 and 20 in frames and steps.max() <= 5
    assert np.all(steps[(frames[1:] > 14) & (frames[1:] <= 32)] == 1)  # every frame of the fast part
    assert len(frames) <= 0.8 * T
    assert len(adaptive_frames(np.zeros(T), np.array([0]), 12.0, 5)) == len(range(0, T, 5)) + 1
    assert len(adaptive_frames(np.full(T, 13.0), np.array([0]), 12.0, 5)) == T
    g = geo.grid_points(W, H, 20)
    clip = Clip(chunk=Chunk(0, 0, T), frames=seq.rgb, depth=None, indices=np.arange(T), fps=seq.fps)
    cfg = Config()
    cfg.track.step_px = 12.0
    t = Counting("flowlk", cfg)
    tr = track_chunk(t, clip, g, [0], cfg)
    seen = adaptive_frames(m, np.array([0]), 12.0, 5)
    assert t.point_frames == 400 * len(seen) and len(seen) < T
    assert_filled_near_tracked(tr, seq.ground_truth_tracks(g), seen, g, agree=0.93)


def test_cameras_see_the_frames_a_trace_reaches(scene):
    """One query frame in a chunk longer than its horizon: the camera stage gets the clip and the
    tracks up to the trace's end (horizon 16 of 40 frames), the next ``chunk.context_frames`` as its
    context; with a query frame whose trace reaches the end, the clip as it was."""
    T = 40
    seq = scene(width=W // 2, height=H // 2, n_frames=T, camera="orbit", object_motion=[(5, 30)], seed=2)
    g = geo.grid_points(W // 2, H // 2, 20)
    clip = Clip(chunk=Chunk(0, 0, T), frames=seq.rgb, depth=seq.depth, indices=np.arange(T), fps=seq.fps)
    cfg = Config()
    cfg.chunk.horizon, cfg.chunk.context_frames = 16, 6
    tr = track_chunk(TRACKERS.create("lk", cfg), clip, g, [0], cfg)
    part, cut = traced_part(clip, tr, [0], cfg)
    assert len(part.frames) == 16 and part.depth.shape[0] == 16 and list(part.indices) == list(range(16))
    assert np.array_equal(part.after, seq.rgb[16:22]) and part.chunk == clip.chunk
    assert cut.uv.shape[0] == cut.vis.shape[0] == cut.conf.shape[0] == 16
    assert np.array_equal(cut.uv, tr.uv[:16], equal_nan=True) and not tr.vis[16:].any()
    whole, same = traced_part(clip, tr, [0, 30], cfg)  # frame 30's trace reaches the chunk's end
    assert whole is clip and same is tr
