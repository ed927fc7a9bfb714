"""The motion pass's two savings measure what the full pass measures: pairs measured at ``pair_fps``
are the full pass's pairs (the frames between take the smaller neighbour), and points around which
nothing changed, tracked on the finest level only, land where all four levels put them."""

from __future__ import annotations

import cv2
import numpy as np

from traceforge.chunking.events import LK_LEVELS, LK_WINDOW, _grid, grid_flow, motion_signal, pair_stride, plan_events
from traceforge.config import ChunkConfig, EventConfig
from traceforge.tracking.lk import lk_fb

from test_events_synthetic import MOTIONS, N_FRAMES, check_against_truth


def test_measured_pairs_are_the_full_pass_pairs_and_the_others_their_smaller_neighbour(scene):
    seq = scene(width=320, height=240, n_frames=N_FRAMES, camera="orbit", object_motion=MOTIONS, seed=2)
    full = motion_signal(seq.rgb, seq.fps, EventConfig())  # pair_fps = 0: every pair
    cfg = EventConfig(pair_fps=15)
    k, s = full.step, pair_stride(cfg, seq.fps)
    assert (k, s) == (1, 2)  # 30 fps: every other pair
    half = motion_signal(seq.rgb, seq.fps, cfg)
    measured = np.arange(k, N_FRAMES, s)
    assert np.array_equal(half.moving[measured], full.moving[measured])
    for t in range(k, N_FRAMES):
        if (t - k) % s:
            after = min(t + s - (t - k) % s, measured[-1])
            want = min(full.moving[t - (t - k) % s], full.moving[after])
            assert half.moving[t] == want, t
    assert half.moving[:k].sum() == 0 and pair_stride(cfg, 5.0) == 1 and pair_stride(cfg, 60.0) == 4
    assert pair_stride(EventConfig(), 60.0) == 1
    # and the chunks still match the true motions (each at most a frame shorter at an end)
    check_against_truth(plan_events(half, cfg, ChunkConfig()).spans, MOTIONS)


def test_points_where_nothing_changed_land_where_the_full_pyramid_puts_them(scene):
    seq = scene(width=320, height=240, n_frames=N_FRAMES, camera="static", object_motion=MOTIONS, seed=2)
    cfg = EventConfig()
    grey = [cv2.cvtColor(f, cv2.COLOR_RGB2GRAY) for f in seq.rgb]
    p = _grid(320, 240, cfg.grid_step)
    n_quiet = 0
    for t in (12, 20, 45, 75):  # the box moves: some points see it, most do not
        a, b = grey[t - 1], grey[t]
        q, ok = grid_flow(a, b, p, cfg)
        q0, ok0 = lk_fb(a, b, p, LK_WINDOW, LK_LEVELS, cfg.fb_max_px, back_from_p=False, iters=20, eps=0.03,
                        min_eig=cfg.min_eig)
        changed = cv2.dilate((cv2.absdiff(a, b) > cfg.still_diff).astype(np.uint8), np.ones((65, 65), np.uint8))
        quiet = changed[p[:, 1].astype(int), p[:, 0].astype(int)] == 0
        busy = ~quiet
        assert np.array_equal(q[busy], q0[busy]) and np.array_equal(ok[busy], ok0[busy])  # the same LK answers
        both = quiet & ok & ok0
        assert np.array_equal(ok[quiet], ok0[quiet]) and np.abs(q[both] - q0[both]).max() < 0.05
        assert 0 < busy.sum() < 0.6 * len(p)
        n_quiet += int(quiet.sum())
    assert n_quiet > 4 * 0.4 * len(p)
    off = EventConfig(still_reach_px=0)
    q, ok = grid_flow(grey[19], grey[20], p, off)
    q0, ok0 = lk_fb(grey[19], grey[20], p, LK_WINDOW, LK_LEVELS, off.fb_max_px, back_from_p=False, iters=20,
                    eps=0.03, min_eig=off.min_eig)
    assert np.array_equal(q, q0) and np.array_equal(ok, ok0)
