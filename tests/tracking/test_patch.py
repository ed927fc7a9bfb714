"""The affine patch alignment of flowlk (traceforge.tracking._patch) on an exactly shifted image."""

from __future__ import annotations

import cv2
import numpy as np

from traceforge.tracking import _patch


def _texture(shape=(240, 320), seed=0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    img = cv2.GaussianBlur(rng.uniform(0, 255, shape).astype(np.float32), (0, 0), 2.0)
    return cv2.normalize(img, None, 0, 255, cv2.NORM_MINMAX).astype(np.uint8)


def test_alignment_finds_a_known_shift_and_survives_a_degenerate_map():
    """A point is found at the shift its image was moved by; a singular or folded map (a layer's
    homography fitted to nearly collinear points) aligns as the identity instead of stopping the clip."""
    ref = _texture()
    shift = np.array([1.6, -0.8], np.float32)
    cur = cv2.warpAffine(ref, np.float32([[1, 0, shift[0]], [0, 1, shift[1]]]), ref.shape[::-1],
                         flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)
    blur = [cv2.GaussianBlur(x.astype(np.float32), (0, 0), _patch.BLUR) for x in (ref, cur)]
    q = np.array([[80, 60], [160, 120], [240, 180]], np.float32)
    A = np.tile(np.eye(2, dtype=np.float32), (3, 1, 1))
    A[1] = 0.0  # singular
    A[2] = [[-1, 0], [0, 1]]  # folded
    m = _patch.align(ref, blur[0], q, A, cur, blur[1], q, 7, 4, 0)
    assert m.ok.all() and np.abs(m.pos - (q + shift)).max() < 0.05
    assert np.all(m.score > 0.98)


def test_a_points_alignment_does_not_depend_on_the_points_aligned_with_it():
    """Each LK tile holds all the context every pyramid level reads, so a point lands on the same
    place whether it is aligned alone, with others, or in another order (before, the coarse level
    read the neighbouring tiles of the mosaic, and the others decided where a point ended)."""
    ref = _texture(seed=1)
    M = np.float32([[np.cos(0.05), -np.sin(0.05), 3.3], [np.sin(0.05), np.cos(0.05), -2.1]])
    cur = cv2.warpAffine(ref, M, ref.shape[::-1], flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)
    blur = [cv2.GaussianBlur(x, (0, 0), _patch.BLUR) for x in (ref, cur)]
    rng = np.random.default_rng(2)
    q = rng.uniform([10, 10], [310, 230], (300, 2)).astype(np.float32)
    A = np.tile(np.eye(2, dtype=np.float32), (len(q), 1, 1))
    pred = q + rng.normal(0, 2.0, q.shape).astype(np.float32)
    for levels in (0, 1):
        every = _patch.align(ref, blur[0], q, A, cur, blur[1], pred, 7, 8, levels)
        perm = rng.permutation(len(q))[:40]
        some = _patch.align(ref, blur[0], q[perm], A[perm], cur, blur[1], pred[perm], 7, 8, levels)
        assert np.array_equal(some.pos, every.pos[perm]) and np.array_equal(some.ok, every.ok[perm])
        truth = q @ M[:, :2].T + M[:, 2]
        good = every.ok & (np.linalg.norm(truth - np.array([[160, 120]]), axis=1) < 80)
        assert good.sum() > 50 and np.median(np.linalg.norm(every.pos[good] - truth[good], axis=1)) < 0.3
