"""Later query grids ride on the tracks already running through their frame
(:mod:`traceforge.tracking._share`), measured against the synthetic scene's exact tracks of every
grid, each from its own frame: a grid every 5 frames of a 48-frame chunk, as the pipeline asks."""

from __future__ import annotations

import numpy as np

from traceforge import geometry as geo
from traceforge.config import Config
from traceforge.registry import TRACKERS
from traceforge.types import Chunk, Clip

W, H, T = 320, 240, 48
STARTS = list(range(0, T - 8, 5))


def score(seq, share_px: float) -> dict:
    g = geo.grid_points(W, H, 20)
    qq = np.concatenate([np.c_[np.full(len(g), s), g] for s in STARTS])
    clip = Clip(chunk=Chunk(0, 0, T), frames=seq.rgb, depth=None, indices=np.arange(T), fps=seq.fps)
    cfg = Config()
    cfg.track.share_px = share_px
    tracker = TRACKERS.create("flowlk", cfg)
    tr = tracker.track(clip, qq)
    errs, agree = [], []
    for i, s in enumerate(STARTS):
        gt = seq.ground_truth_tracks(g, ref=s)
        cols = slice(i * len(g), (i + 1) * len(g))
        uv, vis = tr.uv[s:, cols], tr.vis[s:, cols]
        assert not tr.vis[:s, cols].any() and np.array_equal(uv[0], g.astype(np.float32))
        err = np.linalg.norm(np.nan_to_num(uv, nan=1e6) - gt["uv"], axis=-1)
        errs.append(err[vis & gt["vis"]])
        agree.append((vis == gt["vis"]).mean())
    e = np.concatenate(errs)
    later = tracker._share.on[len(g):]
    return {"derived": float(later.mean()), "median": float(np.median(e)), "within_2px": float((e < 2).mean()),
            "agree": float(np.mean(agree)), "agree_min": float(min(agree))}


def test_a_camera_at_rest_tracks_only_what_moves_again(scene):
    """A static camera, a box that slides and turns, a pole that sweeps past: the later grids'
    background points take the first grid's tracks. Measured: 88 % of the later grids' points
    derived; median error 0.015 px (0.014 with every grid tracked by itself), within 2 px 0.972
    (0.969), visibility agreement 0.950 (0.953), lowest grid 0.907 (0.916): a derived point is
    hidden where its source is. With no point held where its evidence did not change
    (``track.still_grey`` 0, :mod:`traceforge.tracking._still`) the medians are 0.005 and 0.004 px:
    a held point keeps the place of the alignment it was last measured by, which stops at LK's
    0.03 px criterion, instead of refining it frame after frame; the rest is as close (0.972,
    0.949, 0.906)."""
    seq = scene(width=W, height=H, n_frames=T, camera="static", object_motion=[(4, 40)], turn_deg=30.0,
                plain=True, occluder=(8, 40), seed=7)
    shared, alone = score(seq, 1.0), score(seq, 0.0)
    assert alone["derived"] == 0 and shared["derived"] >= 0.7, shared
    assert shared["median"] <= 0.05 and shared["within_2px"] >= alone["within_2px"] - 0.01, (shared, alone)
    assert shared["agree"] >= alone["agree"] - 0.01 and shared["agree_min"] >= 0.88, (shared, alone)


def test_a_moving_camera_tracks_its_later_grids_by_themselves(scene):
    """The orbiting camera leaves few earlier points on a later grid's lattice: about 4 % of the
    later points are derived, and the figures are those of every grid tracked alone (median
    0.060 px against 0.059, within 2 px 0.865 against 0.866, agreement 0.942 both)."""
    seq = scene(width=W, height=H, n_frames=T, camera="orbit", object_motion=[(4, 40)], turn_deg=30.0,
                plain=True, occluder=(8, 40), seed=7)
    s = score(seq, 1.0)
    assert s["derived"] <= 0.1 and s["median"] <= 0.1 and s["within_2px"] >= 0.85 and s["agree"] >= 0.93, s
