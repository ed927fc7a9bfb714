"""Dense depth of the reference frame on the CPU: plane-sweep stereo against posed neighbours.

Fronto-parallel planes of the reference camera, spaced evenly in inverse depth between the sparse
points' depth range, warp each neighbour into the reference view (one homography per plane);
the matching score is zero-mean normalised cross-correlation over a box window (box filters, so
the cost is independent of the window size). Scores are averaged over the neighbours, the best plane
wins, a parabola through its neighbours refines it below one plane step. A pixel is kept when the
winning score is high, the reference patch is textured, and at least two neighbours (or the only
one) individually agree with the winner within one plane step (multi-view consistency), and it agrees
with the median of its 5x5 neighbourhood (isolated mismatches and thin fringes go).
Runs at half resolution; the result is upsampled (nearest) to full resolution. Invalid -> 0.
"""

from __future__ import annotations

import cv2
import numpy as np


_OUTSIDE = -1000.0  # warp fill value; images are in [0, 1]
# A valid pixel whose inverse depth is off the median of its 5x5 neighbourhood (invalid pixels count as
# 0, so a pixel in a mostly empty neighbourhood goes too) by more than this fraction is dropped. Measured
# on 7-Scenes redkitchen against its registered sensor depth (tests/camera/test_colmap_real.py): the
# winner-take-all map's mismatches (often with one usable neighbour, so no multi-view vote) took the mean
# AbsRel of a chunk's depth.png to 12.5 % at a median error of 3 %; with this, 9 %, keeping 91 % of it.
_MEDIAN_TOL = 0.05


def _box(x, r):
    return cv2.boxFilter(x, -1, (2 * r + 1, 2 * r + 1), normalize=True, borderType=cv2.BORDER_REFLECT)


def plane_sweep(ref: np.ndarray, nbrs: list[np.ndarray], K: np.ndarray, nbr_from_ref: list[np.ndarray],
                zmin: float, zmax: float, cc, planes: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Depth (H, W) float32 of grey ``ref`` (0 = unknown) and its score, from grey neighbours with
    poses ``nbr_from_ref`` (4x4). Works at 1/2^cc.stereo_downscale resolution with ``planes`` depth
    hypotheses (default ``cc.stereo_planes``)."""
    H, W = ref.shape
    s = 2.0 ** cc.stereo_downscale
    h, w = int(round(H / s)), int(round(W / s))
    Ks = K.copy()
    Ks[0, 0] /= s
    Ks[1, 1] /= s
    Ks[0, 2] = (K[0, 2] + 0.5) / s - 0.5
    Ks[1, 2] = (K[1, 2] + 0.5) / s - 0.5
    Kinv = np.linalg.inv(Ks)
    a = cv2.resize(ref, (w, h), interpolation=cv2.INTER_AREA).astype(np.float32) / 255.0
    bs = [cv2.resize(b, (w, h), interpolation=cv2.INTER_AREA).astype(np.float32) / 255.0 for b in nbrs]
    r = cc.stereo_window // 2
    mu_a = _box(a, r)
    var_a = np.maximum(_box(a * a, r) - mu_a * mu_a, 0)
    D = cc.stereo_planes if planes is None else planes
    inv = np.linspace(1.0 / zmin, 1.0 / zmax, D)
    n = np.array([0.0, 0.0, 1.0])
    # The mean score over the neighbours per plane, and each neighbour's own best plane (running, so the
    # (neighbours, planes, h, w) volume is never stored; ties keep the first plane, as argmax does).
    agg = np.zeros((D, h, w), np.float32)
    own = [(np.full((h, w), -np.inf, np.float32), np.zeros((h, w), np.int64)) for _ in bs]
    for j, (b, T) in enumerate(zip(bs, nbr_from_ref)):
        R, t = T[:3, :3], T[:3, 3]
        best_j, arg_j = own[j]
        for i, q in enumerate(inv):
            Hm = Ks @ (R + np.outer(t, n) * q) @ Kinv  # ref pixel -> neighbour pixel
            # One warp gives both the image and where it is defined: a bilinear tap outside the
            # neighbour (weights are multiples of 1/32) drags the value far below 0.
            wb = cv2.warpPerspective(b, Hm, (w, h), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                                     borderMode=cv2.BORDER_CONSTANT, borderValue=_OUTSIDE)
            out = wb < 0
            np.copyto(wb, 0, where=out)
            mu_b = _box(wb, r)
            var_b = np.maximum(_box(wb * wb, r) - mu_b * mu_b, 0)
            cov = _box(a * wb, r) - mu_a * mu_b
            z = cov / np.sqrt(var_a * var_b + 1e-8)
            np.copyto(z, -1.0, where=out)
            agg[i] += z
            better = z > best_j
            np.copyto(best_j, z, where=better)
            np.copyto(arg_j, i, where=better)
    agg /= max(len(bs), 1)
    best = np.argmax(agg, axis=0)
    yy, xx = np.mgrid[0:h, 0:w]
    sb = agg[best, yy, xx]
    # Sub-plane refinement (parabola in inverse depth).
    bm, bp = np.clip(best - 1, 0, D - 1), np.clip(best + 1, 0, D - 1)
    s0, s1 = agg[bm, yy, xx], agg[bp, yy, xx]
    den = s0 - 2 * sb + s1
    off = np.where((best > 0) & (best < D - 1) & (den < -1e-6), 0.5 * (s0 - s1) / np.where(den == 0, -1, den), 0.0)
    step = inv[1] - inv[0] if D > 1 else 0.0
    q = inv[best] + np.clip(off, -0.5, 0.5) * step
    depth = (1.0 / q).astype(np.float32)
    # Confidence and multi-view consistency.
    agree = np.zeros((h, w), np.int32)
    for _, arg_j in own:
        agree += (np.abs(arg_j - best) <= 1).astype(np.int32)
    need = min(2, len(bs))
    valid = (sb >= cc.stereo_min_score) & (agree >= need) & (best > 0) & (best < D - 1)
    valid &= np.sqrt(var_a) >= cc.stereo_min_texture
    depth[~valid] = 0.0
    inv_d = np.where(valid, 1.0 / np.maximum(depth, 1e-12), 0).astype(np.float32)
    med = cv2.medianBlur(inv_d, 5)
    valid &= (med > 0) & (np.abs(inv_d - med) <= _MEDIAN_TOL * med)
    depth[~valid] = 0.0
    full = cv2.resize(depth, (W, H), interpolation=cv2.INTER_NEAREST)
    sc = cv2.resize(np.where(valid, sb, 0).astype(np.float32), (W, H), interpolation=cv2.INTER_NEAREST)
    return full, sc
