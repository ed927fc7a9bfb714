"""A plain wall's parallax read off its edges (traceforge.tracking._planes) against the synthetic
scene's exact projections: an orbiting camera, a textured floor and boxes, plain walls. The static
layer's parallax model is fed the exact places of the textured points, as pinned points; the wall's
points have no texture and get their place from the plane fitted to the wall's edges alone."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from traceforge import geometry as geo
from traceforge.tracking._parallax import Parallax
from traceforge.tracking._planes import Planes, gradient, stack

W, H, T = 320, 240, 40


@pytest.fixture(scope="module")
def walls(scene):
    seq = scene(width=W, height=H, n_frames=T, camera="orbit", object_motion=[], plain=True, seed=7)
    q = geo.grid_points(W, H, 20).astype(np.float32)
    grey = [cv2.GaussianBlur(cv2.cvtColor(f, cv2.COLOR_RGB2GRAY), (0, 0), 1.5) for f in seq.rgb]
    return seq, q, grey, seq.ground_truth_tracks(q)


def _run(seq, q, grey, gt, planes: bool):
    """Feed the parallax model the exact places of the textured points in view, frame by frame;
    returns (map place plus parallax, map place) of every point in each frame (T, N, 2)."""
    ref_grad = gradient(grey[0])
    textured = np.hypot(*ref_grad)[np.rint(q[:, 1]).astype(int), np.rint(q[:, 0]).astype(int)] >= 2.0
    par = Parallax(len(q))
    pl = Planes(grey[0], q, np.ones(len(q), bool)) if planes else None
    label = np.zeros(len(q), np.int64)
    out, base = np.full((T, len(q), 2), np.nan), np.full((T, len(q), 2), np.nan)
    for t in range(1, T):
        p = gt["uv"][t].astype(np.float32)
        pinned = np.flatnonzero(textured & gt["vis"][t])
        Hm, _ = cv2.findHomography(q[pinned], p[pinned], cv2.RANSAC, 1.0)  # the dominant plane: the floor
        par.update(t, Hm, q, p, pinned)
        if pl is not None and par.e is not None and par.fitted(t):
            pl.update(stack(grey[t]), Hm, par, label)
        idx = np.arange(len(q))
        base[t] = cv2.perspectiveTransform(q[None].astype(np.float64), Hm)[0]
        out[t] = base[t] + par.shift(Hm, q, idx)
    return out, base


def test_a_plain_walls_points_are_placed_by_the_plane_its_edges_fix(walls):
    seq, q, grey, gt = walls
    with_planes, base = _run(seq, q, grey, gt, planes=True)
    without, _ = _run(seq, q, grey, gt, planes=False)
    pl = Planes(grey[0], q, np.ones(len(q), bool))
    wall = max(pl.regions, key=lambda r: len(r.points)).points  # the back wall, 68 grid points
    assert len(wall) >= 50
    last = slice(T - 10, T)
    err = np.linalg.norm(with_planes[last, wall] - gt["uv"][last, wall], axis=-1)
    err_map = np.linalg.norm(base[last, wall] - gt["uv"][last, wall], axis=-1)
    err_own = np.linalg.norm(without[last, wall] - gt["uv"][last, wall], axis=-1)
    inview = gt["vis"][last, wall]
    # Over the last 10 frames the wall's points are 13.3 px (median; 90th percentile 23 px) off the
    # floor's map, and the parallax model of each point alone leaves them there (no texture to
    # learn it from). The plane fitted to the wall's edges puts them 0.50 px off (1.06 px).
    assert np.median(err_map[inview]) > 8.0 and np.median(err_own[inview]) > 8.0
    assert np.median(err[inview]) < 1.0 and np.percentile(err[inview], 90) < 2.0

