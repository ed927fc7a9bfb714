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
