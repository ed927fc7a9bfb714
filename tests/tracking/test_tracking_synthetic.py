"""The CPU default tracker (flowlk) against the synthetic scene's exact ground truth: texture-poor
walls and box faces, a box that slides while turning 30 degrees, and a pole that sweeps in front of
the table. Figures measured at this commit are in the comments; the issue's goals where not met."""

from __future__ import annotations

import numpy as np
import pytest

from traceforge import geometry as geo
from traceforge.config import Config
from traceforge.registry import TRACKERS
from traceforge.tracking._frames import FrameStore, work_scale
from traceforge.types import Chunk, Clip

from scenetools import tracked

W, H, T = 320, 240, 48


@pytest.fixture(scope="module")
def hard(scene):
    seq = scene(width=W, height=H, n_frames=T, camera="orbit", object_motion=[(4, 40)], turn_deg=30.0,
                plain=True, occluder=(8, 40), seed=7)
    q = geo.grid_points(W, H, 20)
    clip = Clip(chunk=Chunk(0, 0, T), frames=seq.rgb, depth=None, indices=np.arange(T), fps=seq.fps)
    return seq, q, clip, seq.ground_truth_tracks(q)


def reappeared(tr, gt, max_frames: int = 3, tol_px: float = 2.0) -> tuple[int, int]:
    """(re-found, occlusions ending in view): a point is re-found when it is visible and within
    ``tol_px`` of the truth within ``max_frames`` frames of reappearing."""
    err = np.linalg.norm(np.nan_to_num(tr.uv, nan=1e6) - gt["uv"], axis=-1)
    inview = np.all((gt["uv"] >= 0) & (gt["uv"] <= [W - 1, H - 1]), -1)
    ends = gt["vis"][1:] & ~gt["vis"][:-1] & inview[:-1]  # covered in t-1, visible in t
    found = 0
    for t, n in zip(*np.nonzero(ends)):
        w = slice(t + 1, min(t + 1 + max_frames, T))
        found += bool((tr.vis[w, n] & (err[w, n] < tol_px)).any())
    return found, int(ends.sum())


def test_flowlk_on_the_hard_scene(hard):
    seq, q, clip, gt = hard
    tr = tracked("flowlk", clip, q)
    assert tr.tracker == "flowlk" and tr.uv.shape == (T, 400, 2) and np.array_equal(tr.uv[0], q)
    err = np.linalg.norm(np.nan_to_num(tr.uv, nan=1e6) - gt["uv"], axis=-1)
    both = tr.vis & gt["vis"]
    assert np.median(err[both]) <= 0.5  # measured 0.06 px (goal 0.5)
    static = both & (gt["object"] == 0)[None]
    assert np.median(err[static]) <= 0.15  # static points stay drift-free (0.05 px; lk 0.22)
    pinned = both & (tr.conf >= 0.5)
    assert np.percentile(err[pinned], 90) <= 1.0  # points held by their own texture: 0.5 px
    assert np.median(err[both & ~pinned]) > np.median(err[pinned])  # conf tells the two apart
    agree = (tr.vis == gt["vis"]).mean()
    # Measured 0.958 (goal 0.95): 0.956 before a hidden point was also scored where its model places
    # it (:func:`._refind.at_place`), 0.954 before a plain wall's points took its plane's parallax
    # (:mod:`_planes`), 0.961 before the static layer's parallax (:mod:`_parallax`), which bought
    # the re-found figure below and cost this one: the box's first motion, before it
    # has a layer of its own, is explained as parallax, its layer is born a frame later and three
    # of its points stay behind; a table point beside the box is dragged off. Before that: 0.957
    # before an object's carried points read their neighbours' residuals as an affine function,
    # 0.952 before a point re-found by its centre or half window needed no pinned neighbours where
    # the static layer's map is exact, 0.951 before the alignment's tiles held their own context
    # (commit 47cad1e), 0.949 without the half window, 0.944 without the centre window, one
    # homography 0.923. What is left is mostly points the ground truth calls visible, at the right
    # place, whose patch an edge still covers on more than one side.
    assert agree >= 0.95
    found, n = reappeared(tr, gt)
    # Measured 0.901 (335/372; goal 0.90): 0.890 before a hidden textured point was also scored where
    # its model places it (:func:`._refind.at_place`): its alignment slid off that place where the
    # pole's edge or the frame's border still covered part of its window (the right place within 0.1
    # px, the aligned one 7-8 px off). 0.747 before the plain wall's and box 2's points took the
    # parallax of their planes, fitted to their edges (:mod:`_planes`; the back wall's events 9 -> 61
    # of 69, box 2's 0 -> 2 of 6): the floor's homography carried them 5-15 px off before the pole
    # reached them. 0.715 before the static layer's parallax (:mod:`_parallax`), which places a hidden
    # point of the static box by its own depth, not by the floor around it (textured static events 243
    # -> 255 of 270). Before that: 0.704 before an object's carried points read their neighbours'
    # residuals as an affine function, 0.69 before the exact static map waived the pinned neighbours;
    # 0.65 without the centre window, one homography 0.62. What is left (41 of 372, before at_place):
    # 15 points at the right place (within 2 px) not marked visible in time (12 after it, their centre
    # and half windows still below their thresholds there); 7 on the wall, mostly its top rows while
    # the pole covers the static box (the frame's epipole term is carried on: 2-5 px off); 13 on the
    # moving box's layer; 4 on box 2; 2 dragged off.
    assert n > 100 and found / n >= 0.90
    lk = tracked("lk", clip, q)
    assert tr.vis[gt["vis"]].mean() >= lk.vis[gt["vis"]].mean() + 0.4  # 0.96 against 0.41
    assert reappeared(lk, gt)[0] < found


def test_moving_box_keeps_its_own_motion_behind_the_pole(hard):
    """The turning box, which the pole covers almost wholly around frame 24: its points keep the
    box's motion layer (an affine map) while hidden and are searched for when it shows again.
    Measured 0.99 px median at chunk end over its 24 points (goal 1 px), visible at end 0.92; where
    the box's own texture pins them (affine-warped reference), 0.37 px median. Its carried points
    (the plain top face) read their box neighbours' residuals as an affine function of where they
    lie (2.3 px with their weighted mean), and a hidden point is also searched for where the layer
    of most of its pinned neighbours puts it (2.9 px without: two points last pinned before the
    box had its layer stayed where the box had been). What is left: four edge points pinned
    7 px off, where the floor in their window outweighs the box; a plain top point that went
    back to the static layer as the pole left it; and one point still lost.

    Before the alignment's tiles held their own context (commit 47cad1e), LK's coarse level read
    the neighbouring tiles of its mosaic, and which points those were decided the figures: 6.8 px,
    0.79 visible, 0.57 px pinned in grid order, 4.8-8.1 px over 11 random query orders. With one
    homography for the whole grid: 33.8 px, 0.38 visible."""
    seq, q, clip, gt = hard
    tr = tracked("flowlk", clip, q)
    box = gt["moving"]
    err = np.linalg.norm(np.nan_to_num(tr.uv, nan=1e6) - gt["uv"], axis=-1)
    pinned = tr.vis & gt["vis"] & (tr.conf >= 0.5) & box[None]
    assert pinned[T // 2:].sum() >= 50 and np.median(err[pinned]) <= 0.5
    end = gt["vis"][-1] & box
    assert end.sum() >= 20 and np.median(err[-1, end]) <= 1.25
    assert tr.vis[-1, end].mean() >= 0.85


def test_a_plain_box_face_moves_with_its_box_before_a_static_camera(scene):
    """A static camera (a robot's, watching an object being moved): the box slides and turns 30
    degrees, and its plain top face has no texture to pin. Its points move to the box's layer
    because the box's map shows their patch and the static map does not (:mod:`._looks`); before
    that they stayed where the box had been: 33 px median at chunk end (with the pole passing,
    39 px). Measured 3.8 px (0.6 px with the pole); 6.5 and 6.1 px before the box's layer, born
    at frame 12, adopted the points around it that had stopped pinning a frame or two earlier and
    were held where the box had been (:meth:`._layers.Layers.adopt`); 7.1 px with the pole before
    a hidden point was also searched for where most of its pinned neighbours' layer puts it. The
    static points stay within 1 px (0.998)."""
    for occ in (None, (8, 40)):
        seq = scene(width=W, height=H, n_frames=T, camera="static", object_motion=[(4, 40)], turn_deg=30.0,
                    plain=True, occluder=occ, seed=7)
        q = geo.grid_points(W, H, 20)
        clip = Clip(chunk=Chunk(0, 0, T), frames=seq.rgb, depth=None, indices=np.arange(T), fps=seq.fps)
        gt = seq.ground_truth_tracks(q)
        tr = tracked("flowlk", clip, q)
        err = np.linalg.norm(np.nan_to_num(tr.uv, nan=1e6) - gt["uv"], axis=-1)
        end = gt["vis"][-1] & gt["moving"]
        assert end.sum() >= 15 and np.median(err[-1, end]) <= 5.0, occ
        static = tr.vis & gt["vis"] & (gt["object"] == 0)[None]
        assert (err[static] <= 1.0).mean() >= 0.99, occ  # 0.998 and 0.994


def test_tracks_do_not_depend_on_the_query_order(hard):
    seq, q, clip, gt = hard
    qq = np.concatenate([np.c_[np.zeros(len(q)), q], np.c_[np.full(len(q), 6.0), q]])
    perm = np.random.default_rng(3).permutation(len(qq))
    tracker = TRACKERS.create("flowlk", Config())
    a = tracker.track(clip, qq)
    b = tracker.track(clip, qq[perm])
    assert np.array_equal(a.uv[:, perm], b.uv, equal_nan=True)
    assert np.array_equal(a.vis[:, perm], b.vis) and np.array_equal(a.conf[:, perm], b.conf)


def test_queries_from_several_frames_share_the_clip_cache(hard):
    """(N, 3) queries (t, u, v): a grid started at frame 16 gives the same tracks as tracking the
    clip cut at frame 16, and the second grid reuses the flow the first one computed. (With
    ``share_px`` 0: a later grid's point on an earlier one's track rides on it, tests/tracking/test_share.py.)"""
    seq, q, clip, gt = hard
    clip = Clip(chunk=clip.chunk, frames=clip.frames, depth=None, indices=clip.indices, fps=clip.fps)
    cfg = Config()
    cfg.track.share_px = 0.0
    tracker = TRACKERS.create("flowlk", cfg)
    tracker.track(clip, q)
    store = FrameStore.of(clip, work_scale((W, H), cfg.track.work_size), cfg.track.flow_scale,
                          cfg.track.flow_preset)
    flows = dict(store._flow)
    assert len(flows) == T - 1
    q3 = np.concatenate([np.c_[np.zeros(len(q)), q], np.c_[np.full(len(q), 16), q]])
    both = tracker.track(clip, q3)
    assert all(store._flow[k] is v for k, v in flows.items())  # nothing recomputed
    late = both.uv[:, 400:]
    assert np.all(np.isnan(late[:16])) and not both.vis[:16, 400:].any()
    cut = Clip(chunk=Chunk(0, 16, T), frames=clip.frames[16:], depth=None, indices=clip.indices[16:], fps=clip.fps)
    alone = tracker.track(cut, q)
    assert np.array_equal(both.vis[16:, 400:], alone.vis)
    assert np.allclose(late[16:], alone.uv, atol=1e-4, equal_nan=True)
    with pytest.raises(ValueError):
        tracker.track(clip, np.c_[np.full(len(q), T), q])


def test_flow_is_sampled_at_more_points_than_opencv_maps_have_rows(hard):
    """cv2.remap refuses maps of more than 32767 rows: 40,000 points at once (many query grids of a
    long chunk) are sampled exactly as in small batches."""
    seq, q, clip, gt = hard
    cfg = Config()
    store = FrameStore.of(clip, work_scale((W, H), cfg.track.work_size), cfg.track.flow_scale, cfg.track.flow_preset)
    pts = np.random.default_rng(0).uniform([0, 0], [W - 1, H - 1], (40_000, 2)).astype(np.float32)
    big = store.sample_flow(0, 1, pts)
    small = np.concatenate([store.sample_flow(0, 1, pts[i:i + 1000]) for i in range(0, len(pts), 1000)])
    assert big.shape == (40_000, 2) and np.array_equal(big, small)
