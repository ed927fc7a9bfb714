"""Batched affine-warped alignment of reference patches (the pinning step of
:mod:`traceforge.tracking.flowlk`).

OpenCV's pyramidal LK aligns a translation-only window and its Python binding cannot take a warped
template, so a patch on a surface that turns drifts. Here every point has its own 2x2 map ``A``
(reference-frame offsets -> current-frame offsets). One ``cv2.remap`` call builds a mosaic whose
tile k is point k's reference neighbourhood warped through ``A``; OpenCV's LK then aligns each
tile's centre in the current frame, which is the C++ speed of LK with per-point affine templates.
Each LK tile holds all the context that LK's pyramid reads around it (:class:`_LKMosaic`), so a
point's solution does not depend on which points are aligned with it.
The zero-normalised cross-correlation (NCC) at the solution, at full detail and blurred, tells a
point that matches its reference from one that is covered. Tile stacks stay in the mosaic's
(rows, S, cols, S) layout throughout: statistics are read from it, no tile is copied out.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import cv2
import numpy as np

from .lk import lk_step

BLUR = 1.5  # sigma, pixels, of the blurred score (motion blur of a few pixels barely lowers it)
# Half side of the centre window of ``score_centre``: a point whose centre shows but whose window is
# half covered by a nearby edge (an object passed in front of its neighbourhood) still matches there.
CENTRE = 3


@lru_cache(maxsize=32)
def _grid(r: int) -> np.ndarray:
    """(S, S, 2) pixel offsets of a tile of radius r (cached, read-only: built thousands of times a clip)."""
    o = np.arange(-r, r + 1, dtype=np.float32)
    ox, oy = np.meshgrid(o, o)
    g = np.stack([ox, oy], -1)
    g.flags.writeable = False
    return g


def _per_tile(v: np.ndarray, rows: int, cols: int) -> np.ndarray:
    """(n,) per-tile values -> (rows, 1, cols, 1), zero-padded to whole rows."""
    out = np.zeros(rows * cols, np.float32)
    out[:len(v)] = v
    return out.reshape(rows, 1, cols, 1)


def _maps(centres: np.ndarray, r: int, A: np.ndarray | None, cols: int, extra: int = 0
          ) -> tuple[np.ndarray, np.ndarray]:
    """Sampling maps (rows S, cols S) of tiles (S = 2 r + 1 + ``extra``: offsets -r .. r + extra)
    around ``centres`` (N, 2), laid out row-major ``cols`` to a row, optionally through per-point
    maps ``A`` (N, 2, 2) of the offsets. Built in the layout directly: a wide mosaic remaps about
    2.5x faster than a column of tiles."""
    n, s = len(centres), 2 * r + 1 + extra
    rows = -(-n // cols)
    o = np.arange(-r, r + 1 + extra, dtype=np.float32)
    ox, oy = o[None, None, None, :], o[None, :, None, None]
    cx, cy = _per_tile(centres[:, 0], rows, cols), _per_tile(centres[:, 1], rows, cols)
    if A is None:
        mx = np.broadcast_to(cx + ox, (rows, s, cols, s))
        my = np.broadcast_to(cy + oy, (rows, s, cols, s))
    else:
        a = [[_per_tile(A[:, i, j], rows, cols) for j in range(2)] for i in range(2)]
        mx = cx + a[0][0] * ox + a[0][1] * oy
        my = cy + a[1][0] * ox + a[1][1] * oy
    return (np.ascontiguousarray(mx).reshape(rows * s, cols * s),
            np.ascontiguousarray(my).reshape(rows * s, cols * s))


def _square(n: int) -> int:
    return max(1, int(np.ceil(np.sqrt(n))))


def mosaic(img: np.ndarray, centres: np.ndarray, r: int, A: np.ndarray | None = None,
           cols: int | None = None) -> np.ndarray:
    """Tiles of ``img`` around ``centres`` (bilinear, border replicated) as a (rows, S, cols, S)
    float32 array: tile k is ``[k // cols, :, k % cols, :]``; the padding tiles of the last row
    are junk. Every tile statistic below reads this layout, so no tile is ever copied out."""
    cols = cols or _square(len(centres))
    mx, my = _maps(centres, r, A, cols)
    s = 2 * r + 1
    out = cv2.remap(img, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    return out.reshape(-1, s, cols, s).astype(np.float32)


def _pick(t: np.ndarray, k: np.ndarray) -> np.ndarray:
    """Tiles ``k`` of a (rows, S, cols, S) stack as a (len(k), S, 1, S) stack (one tile a row, copied)."""
    cols = t.shape[2]
    return t[k // cols, :, k % cols, :][:, :, None, :]


def _centre(t: np.ndarray, h: int, c: int | None = None) -> np.ndarray:
    """The (2h+1)^2 window around offset ``c`` (default: the middle) of every tile of a (rows, S,
    cols, S) stack (a view)."""
    c = t.shape[1] // 2 if c is None else c
    return t[:, c - h:c + h + 1, :, c - h:c + h + 1]


@lru_cache(maxsize=32)
def _weights(h: int) -> np.ndarray:
    """Gaussian weights over a (2h+1)^2 window, as the (2h+1,) factor of a separable window (the
    window is its outer product with itself; it sums to 1): the centre counts most, so an occluding
    edge lowers the score before it reaches the point."""
    o = np.arange(-h, h + 1, dtype=np.float32)
    g = np.exp(-0.5 * (o / max(0.6 * h, 1.0)) ** 2)
    g /= g.sum()
    g.flags.writeable = False
    return g


def _wsum(p: np.ndarray, g: np.ndarray) -> np.ndarray:
    """Weighted sum over each tile of a (rows, S, cols, S) stack with the separable window ``g``
    (:func:`_weights`) -> (rows cols,) in tile order. Two matrix-vector products: 2.5x faster than
    one einsum over the outer product."""
    return np.matmul(g, np.matmul(p, g)).reshape(-1)


def _stats(p: np.ndarray, w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    mu = _wsum(p, w)
    d = p - mu.reshape(p.shape[0], 1, p.shape[2], 1)
    return mu, np.sqrt(np.maximum(_wsum(d * d, w), 1e-6))


def ncc(a: np.ndarray, b: np.ndarray, w: np.ndarray, stats: tuple | None = None) -> np.ndarray:
    """Weighted zero-normalised cross-correlation (rows cols,) of two tile stacks of one layout;
    ``stats``: their :func:`_stats` ((mean, sd) of a, (mean, sd) of b) where already known."""
    (ma, sa), (mb, sb) = stats or (_stats(a, w), _stats(b, w))
    shape = (a.shape[0], 1, a.shape[2], 1)
    return _wsum((a - ma.reshape(shape)) * (b - mb.reshape(shape)), w) / (sa * sb)


def _texture(t: np.ndarray, half: int) -> np.ndarray:
    """Smaller structure-tensor eigenvalue (rows cols,) of each (2 half + 1)^2 tile, grey^2 per pixel."""
    gx = 0.5 * (t[:, 1:-1, :, 2:] - t[:, 1:-1, :, :-2])
    gy = 0.5 * (t[:, 2:, :, 1:-1] - t[:, :-2, :, 1:-1])
    wi = _weights(half - 1)
    a, b, cc = (_wsum(x, wi) for x in (gx * gx, gx * gy, gy * gy))
    return 0.5 * (a + cc) - np.sqrt(0.25 * (a - cc) ** 2 + b * b)


@dataclass
class Match:
    pos: np.ndarray  # (N, 2) aligned positions
    ok: np.ndarray  # (N,) LK converged inside its tile
    score: np.ndarray  # (N,) NCC with the warped reference at full detail
    score_blur: np.ndarray  # (N,) the same after blurring both (robust to motion blur)
    score_centre: np.ndarray  # (N,) the sharp score over the centre window only (CENTRE px each side)
    texture: np.ndarray  # (N,) smaller structure-tensor eigenvalue of the template (grey^2 / px)
    mean_change: np.ndarray  # (N,) |mean grey level - the reference's|
    sd_rise: np.ndarray  # (N,) grey-level spread minus the reference's


def out_of_view(pos: np.ndarray) -> Match:
    """The match of points at ``pos`` (N, 2) that were not aligned because they are taken to be out
    of view: not converged, no texture, scores NaN, their patch changed (``mean_change`` inf)."""
    n = len(pos)
    nan = np.full(n, np.nan, np.float32)
    return Match(pos=np.asarray(pos, np.float32).reshape(n, 2).copy(), ok=np.zeros(n, bool), score=nan,
                 score_blur=nan.copy(), score_centre=nan.copy(), texture=np.zeros(n, np.float32),
                 mean_change=np.full(n, np.inf, np.float32), sd_rise=np.zeros(n, np.float32))


def take(m: Match, rows: np.ndarray) -> Match:
    """The rows ``rows`` of match ``m``."""
    return Match(**{f: getattr(m, f)[rows] for f in Match.__dataclass_fields__})


@dataclass
class Group:
    """Points of one reference frame to align: its grey image and blurred copy, the points ``q``
    (N, 2) in it, their maps ``A`` (N, 2, 2) and predicted positions ``pred`` (N, 2) in the frame."""
    ref: np.ndarray
    ref_blur: np.ndarray
    q: np.ndarray
    A: np.ndarray
    pred: np.ndarray


def align(ref: np.ndarray, ref_blur: np.ndarray, q: np.ndarray, A: np.ndarray, cur: np.ndarray,
          cur_blur: np.ndarray, pred: np.ndarray, half: int, search: int, levels: int = 1,
          min_texture: float = 0.0, blur_below: float = 1.0) -> Match:
    """Align the reference patches of ``ref`` at ``q`` (N, 2), warped by ``A``, to ``cur`` starting at
    ``pred`` (N, 2); ``ref_blur``, ``cur_blur`` are the images blurred by :data:`BLUR` (computed once
    per frame). ``half``: half window of the alignment and the scores; ``search``: how far the
    solution may move, pixels; ``levels``: LK's pyramid levels above full resolution. Points whose
    template has less texture than ``min_texture`` are not aligned (``ok`` False, scored at
    ``pred``): LK has nothing to lock onto there; with ``search`` 0 no point is aligned, all are
    scored at ``pred``. ``blur_below``: see :func:`score`. The scores of a
    point whose solution lies more than ``search`` + 1 px outside the frame are junk: no place in
    the frame is within ``search`` of it, so its caller has no use for them."""
    return align_groups([Group(ref, ref_blur, q, A, pred)], cur, cur_blur, half, search, levels, min_texture,
                        blur_below)[0]


def align_groups(groups: list[Group], cur: np.ndarray, cur_blur: np.ndarray, half: int, search: int,
                 levels: int = 1, min_texture: float = 0.0, blur_below: float = 1.0) -> list[Match]:
    """:func:`align` of the points of several reference frames (query grids) at once, one match per
    group: their LK tiles share the LK calls (each call sets up its images at the frame's size, and
    many query grids made it one call per grid), with the same result as aligning each group alone
    (each tile holds its own context)."""
    if not groups:
        return []
    H, W = cur.shape[:2]
    Ainv = [inverse(g.A) for g in groups]
    # At full resolution LK reads only the tile it aligns, so the scored templates are the centres
    # of its own mosaic; a pyramid level needs tiles with more context (_LKMosaic), built apart for
    # the points it aligns.
    if levels == 0:
        lk = _LKMosaic([(g.ref, g.q, a) for g, a in zip(groups, Ainv)], (H, W), half, 0)
        t_c = [lk.centres(half, i) for i in range(len(groups))]
    else:
        t_c = [mosaic(g.ref, g.q, half, a) for g, a in zip(groups, Ainv)]
    texture = [_texture(t, half)[:len(g.q)] for t, g in zip(t_c, groups)]
    run = [np.flatnonzero(x >= min_texture) for x in texture]
    if search == 0:  # nothing may move: scored where predicted, LK not run
        run = [i[:0] for i in run]
    if levels:
        lk = _LKMosaic([(g.ref, g.q[i], a[i]) for g, a, i in zip(groups, Ainv, run)], (H, W), half, levels)
        slots = [lk.first[j] + np.arange(len(i)) for j, i in enumerate(run)]
    else:
        slots = [lk.first[j] + i for j, i in enumerate(run)]
    pos = [np.asarray(g.pred, np.float32).copy() for g in groups]
    out, st = lk.align(np.concatenate(slots), cur, np.concatenate([p[i] for p, i in zip(pos, run)]))
    out_at = np.cumsum([0] + [len(i) for i in run])
    matches = []
    for j, (g, i) in enumerate(zip(groups, run)):
        o, s_ = out[out_at[j]:out_at[j + 1]], st[out_at[j]:out_at[j + 1]]
        ok = np.zeros(len(g.q), bool)
        p = pos[j]
        ok[i] = s_ & np.all(np.isfinite(o), 1) & (np.abs(o - p[i]).max(axis=1) <= search)
        p[i] = np.where(ok[i, None], o, p[i])
        # A point more than ``search`` + 1 px outside the frame is scored at a stand-in place inside
        # it: OpenCV samples outside the image about five times slower, and such scores are junk.
        far = np.any((p < -(search + 1)) | (p > np.array([W, H]) + search), axis=1)
        at = np.where(far[:, None], np.clip(p, half + 2, np.array([W, H]) - half - 3), p) if far.any() else p
        m = score(g.ref_blur, g.q, Ainv[j], cur, cur_blur, at, half, t_c[j], t_c[j].shape[2], texture[j],
                  blur_below, min_texture)
        m.pos, m.ok = p, ok
        matches.append(m)
    return matches


class _LKMosaic:
    """Reference patches of one or more groups ``(ref, q (N, 2), Ainv (N, 2, 2))`` (each map current
    -> reference offsets), as tiles of images the size of the frame (OpenCV's LK wants two images of
    one size), aligned by pyramidal LK in the current frame; each group's tiles start on a row of
    their own (``first``: its first tile). Each tile holds all the context that every pyramid
    level's window, derivatives and smoothing read, so no point's solution depends on which points
    share a mosaic or where its tile lies; points that do not fit one frame-sized image go to the
    next (padding the current frame would change how LK treats its edges). The pitch is a multiple
    of two per level, so a tile centre lies at the same sub-pixel place at every level."""

    def __init__(self, groups: list[tuple[np.ndarray, np.ndarray, np.ndarray]], size: tuple[int, int], half: int,
                 levels: int):
        H, W = size
        k = 2 ** levels
        # Context, pixels: the window plus a pixel for interpolation and one for the derivatives,
        # doubled at each level plus the pyramid's smoothing. Above full resolution the radius is
        # odd, so the coarse level reads each template between pixels (a 2x2 box filter): with
        # whole-pixel centres fr1_rpy's fastest chunk [48, 96) was tracked 0.87 -> 0.78, delta_avg
        # 0.714 -> 0.618.
        r = k * (half + 2) + 2 * (k - 1)
        if levels:
            r += 1 - r % 2
        self.half, self.levels, self.r, self.p = half, levels, r, 2 * r + k
        self.cols = max(1, W // self.p)
        self.per = self.cols * max(1, H // self.p)  # tiles per frame-sized image
        self.size = size
        parts, self.first, self._rows = [], [], []
        row = 0
        for ref, q, Ainv in groups:
            self.first.append(row * self.cols)
            self._rows.append(-(-len(q) // self.cols))
            row += self._rows[-1]
            if len(q):
                mx, my = _maps(q, r, Ainv, self.cols, extra=k - 1)
                parts.append(cv2.remap(ref, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE))
        self.tiles = np.concatenate(parts) if parts else np.zeros((0, self.cols * self.p), np.uint8)

    def centres(self, h: int, group: int = 0) -> np.ndarray:
        """The centre (2h+1)^2 windows of a group's tiles as a (rows, 2h+1, cols, 2h+1) float32 stack."""
        a = self.first[group] // self.cols * self.p
        t = self.tiles[a:a + self._rows[group] * self.p]
        return _centre(t.reshape(-1, self.p, self.cols, self.p), h, self.r).astype(np.float32)

    def align(self, idx: np.ndarray, cur: np.ndarray, pred: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Tiles ``idx`` aligned in ``cur`` from ``pred`` (len(idx), 2) -> (positions, converged)."""
        H, W = self.size
        p, r, cols = self.p, self.r, self.cols
        out = np.empty((len(idx), 2), np.float32)
        st = np.zeros(len(idx), bool)
        rows_per = self.per // cols
        for b in np.unique(idx // self.per):
            on = np.flatnonzero(idx // self.per == b)
            band = self.tiles[b * rows_per * p:(b + 1) * rows_per * p]
            img = cur
            if band.shape[0] > H or band.shape[1] > W:  # a frame smaller than one tile
                big = (max(H, band.shape[0]), max(W, band.shape[1]))
                img = cv2.copyMakeBorder(cur, 0, big[0] - H, 0, big[1] - W, cv2.BORDER_REPLICATE)
            tmpl = cv2.copyMakeBorder(band, 0, img.shape[0] - band.shape[0], 0, img.shape[1] - band.shape[1],
                                      cv2.BORDER_CONSTANT)
            slot = idx[on] - b * self.per
            c = np.stack([(slot % cols) * p + r, (slot // cols) * p + r], -1).astype(np.float32)
            out[on], st[on], _ = lk_step(tmpl, img, c, 2 * self.half + 1, self.levels, guess=pred[on], iters=10,
                                         eps=0.03)
        return out, st


def inverse(A: np.ndarray) -> np.ndarray:
    """Inverses (N, 2, 2) of maps ``A`` (N, 2, 2), in closed form (for 400 maps 50 us against 232 us
    for ``np.linalg.det`` and ``inv``, with equal results), with the folded, degenerate or
    non-finite maps replaced by the identity: a layer's homography fitted to a few nearly collinear
    points can have a singular Jacobian, and one such point must not stop the clip."""
    a = A.astype(np.float64)
    det = a[:, 0, 0] * a[:, 1, 1] - a[:, 0, 1] * a[:, 1, 0]
    bad = ~np.isfinite(det) | (det < 0.05) | (det > 20.0)
    if bad.any():
        a[bad], det[bad] = np.eye(2), 1.0
    inv = np.stack([np.stack([a[:, 1, 1], -a[:, 0, 1]], -1), np.stack([-a[:, 1, 0], a[:, 0, 0]], -1)], 1)
    return (inv / det[:, None, None]).astype(A.dtype)


def score(ref_blur: np.ndarray, q: np.ndarray, Ainv: np.ndarray, cur: np.ndarray, cur_blur: np.ndarray,
          pos: np.ndarray, half: int, t_c: np.ndarray, cols: int, texture: np.ndarray, blur_below: float = 1.0,
          min_texture: float = 0.0) -> Match:
    """The match (``ok`` all True) of templates ``t_c`` (a :func:`mosaic` stack, ``cols`` to a row,
    of (2 half + 1)^2 tiles: the reference patches at ``q`` warped by the inverse of ``Ainv``, with
    ``texture`` (N,)) with ``cur`` at ``pos``. The blurred and the centre scores are computed only
    for templates with at least ``min_texture``, the blurred one only where the sharp score is below
    ``blur_below``: they are only read there (a textured point is judged covered when both its sharp
    and blurred scores are low; a texture-poor one by its mean and spread). Elsewhere both equal the
    sharp score. On fr1_rpy five in six scored points are texture-poor, and the blurred score was a
    quarter of the tracker's time."""
    n = len(q)
    w = _weights(half)
    cur_c = mosaic(cur, pos, half, cols=cols)
    (mt, st_), (mc, sc) = stats = _stats(t_c, w), _stats(cur_c, w)
    sharp = ncc(t_c, cur_c, w, stats)[:n]
    blurred = sharp.copy()
    textured = texture >= min_texture
    low = np.flatnonzero((sharp < blur_below) & textured)
    if len(low):
        # Blurring then warping the reference equals warping then blurring for the mild maps used here.
        t_b = mosaic(ref_blur, q[low], half + 2, Ainv[low])
        c_b = mosaic(cur_blur, pos[low], half + 2)
        blurred[low] = ncc(t_b, c_b, _weights(half + 2))[:len(low)]
    centre = sharp.copy()
    tx = np.flatnonzero(textured)
    if len(tx):
        centre[tx] = ncc(_pick(_centre(t_c, CENTRE), tx), _pick(_centre(cur_c, CENTRE), tx), _weights(CENTRE))
    return Match(pos=np.asarray(pos, np.float32), ok=np.ones(n, bool), score=sharp, score_blur=blurred,
                 score_centre=centre, texture=texture, mean_change=np.abs(mc - mt)[:n], sd_rise=(sc - st_)[:n])


def difference(ref: np.ndarray, q: np.ndarray, A: np.ndarray, cur: np.ndarray, pos: np.ndarray, half: int
               ) -> np.ndarray:
    """(N,) centre-weighted mean absolute grey difference between the reference patches at ``q``
    warped by ``A`` (reference -> current offsets) and ``cur`` at ``pos``."""
    if not len(q):
        return np.zeros(0, np.float32)
    cols = _square(len(q))
    t = mosaic(ref, q, half, inverse(A), cols=cols)
    c = mosaic(cur, pos, half, cols=cols)
    return _wsum(np.abs(t - c), _weights(half))[:len(q)]


def side_score(ref: np.ndarray, q: np.ndarray, A: np.ndarray, cur: np.ndarray, pos: np.ndarray, half: int
               ) -> np.ndarray:
    """(N,) the best zero-normalised cross-correlation of the reference patches at ``q`` warped by
    ``A`` with ``cur`` at ``pos`` over the top, bottom, left and right halves of the window, each with
    the centre line (uniform weights): an occluding edge covers one side of a window, so the point
    shows while the other side still matches. Computed apart from :func:`score` for the few points
    that need it (for every textured point it was a twentieth of the tracker's time)."""
    if not len(q):
        return np.zeros(0, np.float32)
    a = mosaic(ref, q, half, inverse(A), cols=1)[:, :, 0]  # (N, S, S): one tile a row
    b = mosaic(cur, pos, half, cols=1)[:, :, 0]
    c = a.shape[1] // 2
    best = np.full(len(a), -1.0, np.float32)
    for rows, cols in ((slice(0, c + 1), slice(None)), (slice(c, None), slice(None)),
                       (slice(None), slice(0, c + 1)), (slice(None), slice(c, None))):
        x, y = (v[:, rows, cols].reshape(len(v), -1) for v in (a, b))
        x, y = x - x.mean(1, keepdims=True), y - y.mean(1, keepdims=True)
        r = (x * y).sum(1) / np.sqrt(np.maximum((x * x).sum(1) * (y * y).sum(1), 1e-6))
        best = np.maximum(best, r)
    return best


def search(ref_blur: np.ndarray, q: np.ndarray, A: np.ndarray, cur_blur: np.ndarray, pred: np.ndarray,
           half: int, radius: int, step: int = 2, exclude: int = 2) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Exhaustive NCC search (``cv2.matchTemplate``) of each warped reference patch within ``radius``
    pixels of ``pred``, on the blurred images sampled every ``step`` pixels: the wide re-find of a point
    whose prediction is too far off for LK (after a long occlusion the prediction can be tens of pixels
    off). Returns (positions (N, 2), best score (N,), margin (N,)): the margin is the best score minus
    the best one more than ``exclude`` samples away, so repeated texture (two equally good places)
    reads as ambiguous."""
    n = len(q)
    pos = np.asarray(pred, np.float32).copy()
    best = np.full(n, -1.0, np.float32)
    margin = np.zeros(n, np.float32)
    if not n:
        return pos, best, margin
    k = max(1, half // step)
    g = _grid(k) * step
    Ainv = inverse(A).astype(np.float32)
    off = np.einsum("nij,abj->nabi", Ainv, g)  # (N, S, S, 2) template offsets in the reference
    t_maps = q[:, None, None, :].astype(np.float32) + off
    m = -(-radius // step) + k
    tiles = cv2.remap(cur_blur, *(np.ascontiguousarray(x) for x in _tile_maps(pred, m, step)), cv2.INTER_LINEAR,
                      borderMode=cv2.BORDER_REPLICATE).reshape(n, 2 * m + 1, 2 * m + 1)
    tmpl = cv2.remap(ref_blur, np.ascontiguousarray(t_maps[..., 0].reshape(-1, 2 * k + 1)),
                     np.ascontiguousarray(t_maps[..., 1].reshape(-1, 2 * k + 1)), cv2.INTER_LINEAR,
                     borderMode=cv2.BORDER_REPLICATE).reshape(n, 2 * k + 1, 2 * k + 1)
    flat = tmpl.reshape(n, -1).std(axis=1) < 1e-3
    for i in np.flatnonzero(~flat):
        r = cv2.matchTemplate(tiles[i], tmpl[i], cv2.TM_CCOEFF_NORMED)
        _, b, _, (x, y) = cv2.minMaxLoc(r)
        r[max(0, y - exclude):y + exclude + 1, max(0, x - exclude):x + exclude + 1] = -1.0
        best[i], margin[i] = b, b - r.max()
        pos[i] = pred[i] + (np.array([x, y], np.float32) - (m - k)) * step
    return pos, best, margin


def _tile_maps(centres: np.ndarray, m: int, step: int) -> tuple[np.ndarray, np.ndarray]:
    """Sampling maps of (2m+1)^2 tiles every ``step`` pixels around ``centres``, stacked vertically."""
    g = _grid(m) * step
    n, s = len(centres), 2 * m + 1
    mx = (centres[:, 0, None, None] + g[None, ..., 0]).astype(np.float32).reshape(n * s, s)
    my = (centres[:, 1, None, None] + g[None, ..., 1]).astype(np.float32).reshape(n * s, s)
    return mx, my


def merge(a: Match, rows: np.ndarray, b: Match, sel: np.ndarray) -> Match:
    """Match ``a`` with its rows ``rows`` replaced by the rows ``sel`` of match ``b``."""
    out = {}
    for f in Match.__dataclass_fields__:
        x = getattr(a, f).copy()
        x[rows] = getattr(b, f)[sel]
        out[f] = x
    return Match(**out)


def pick(a: Match, rows: np.ndarray, b: Match, use_b: np.ndarray) -> Match:
    """Per point, match ``b`` where ``use_b`` else row ``rows`` of match ``a``."""
    out = {}
    for f in Match.__dataclass_fields__:
        x, y = getattr(a, f)[rows], getattr(b, f)
        out[f] = np.where(use_b.reshape((-1,) + (1,) * (x.ndim - 1)), y, x)
    return Match(**out)
