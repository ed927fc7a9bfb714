"""Batched affine-warped alignment of reference patches (the pinning step of
:mod:`traceforge.tracking.flowlk`).

OpenCV's pyramidal LK aligns a translation-only window and its Python binding cannot take a warped
template, so a patch on a surface that turns drifts. Here every point has its own 2x2 map ``A``
(reference-frame offsets -> current-frame offsets). A mosaic (:mod:`._tiles`: the points of all
query grids in one layout, one ``cv2.remap`` per grid) holds as its tiles the points' reference
neighbourhoods warped through their ``A``; OpenCV's LK then aligns each
tile's centre in the current frame, which is the C++ speed of LK with per-point affine templates.
Each LK tile holds all the context that LK's pyramid reads around it (:class:`_LKMosaic`), so a
point's solution does not depend on which points are aligned with it.
The zero-normalised cross-correlation (NCC) at the solution, at full detail and blurred, tells a
point that matches its reference from one that is covered. Tile stacks stay in the mosaic's
(rows, S, cols, S) layout throughout: statistics are read from it, no tile is copied out.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from functools import lru_cache

import cv2
import numpy as np

from . import _tiles
from ._tiles import Layout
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
class Refs:
    """The reference frames of points to align: their grey images and blurred copies by group id
    (a grid's query frame), and each point's group ``gid`` (N,)."""
    grey: Mapping[int, np.ndarray]
    blur: Mapping[int, np.ndarray]
    gid: np.ndarray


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
    refs = Refs({0: ref}, {0: ref_blur}, np.zeros(len(q), np.int64))
    return align_refs(refs, q, A, cur, cur_blur, pred, half, search, levels, min_texture, blur_below)


def align_refs(refs: Refs, q: np.ndarray, A: np.ndarray, cur: np.ndarray, cur_blur: np.ndarray, pred: np.ndarray,
               half: int, search: int, levels: int = 1, min_texture: float = 0.0, blur_below: float = 1.0) -> Match:
    """:func:`align` of the points of several reference frames (query grids) at once: their tiles
    share one layout (:mod:`._tiles`) and the LK calls (each call sets up its images at the frame's
    size), with the same tiles and LK solutions as aligning each group alone (each tile holds its
    own context)."""
    n = len(q)
    if not n:
        return out_of_view(np.zeros((0, 2)))
    H, W = cur.shape[:2]
    Ainv = inverse(A)
    # At full resolution LK reads only the tile it aligns, so the scored templates are the centres
    # of its own mosaic; a pyramid level needs tiles with more context (_LKMosaic), built apart for
    # the points it aligns.
    if levels == 0 and search > 0:
        lk = _LKMosaic(refs.grey, refs.gid, q, Ainv, (H, W), half, 0)
        lay, t_c = lk.layout, lk.centres(half)
    elif levels == 0:  # scored only: the LK tiles' layout (the scores' sums follow it), not their context
        lay = Layout.of(refs.gid, n, _LKMosaic.shape(W, half, 0)[2])
        t_c = _tiles.mosaic(refs.grey, lay, q, half, Ainv)
    else:
        lay = Layout.of(refs.gid, n)
        t_c = _tiles.mosaic(refs.grey, lay, q, half, Ainv)
    texture = _texture(t_c, half)[lay.slot]
    run = np.flatnonzero(texture >= min_texture) if search > 0 else np.zeros(0, np.int64)
    if levels:
        lk = _LKMosaic(refs.grey, refs.gid[run], q[run], Ainv[run], (H, W), half, levels)
        slots = lk.layout.slot
    else:
        slots = lay.slot[run]  # the LK mosaic's layout (none is built when nothing is aligned)
    pos = np.asarray(pred, np.float32).copy()
    ok = np.zeros(n, bool)
    if len(run):
        o, s_ = lk.align(slots, cur, pos[run])
        ok[run] = s_ & np.all(np.isfinite(o), 1) & (np.abs(o - pos[run]).max(axis=1) <= search)
        pos[run] = np.where(ok[run, None], o, pos[run])
    # A point more than ``search`` + 1 px outside the frame is scored at a stand-in place inside
    # it: OpenCV samples outside the image about five times slower, and such scores are junk.
    far = np.any((pos < -(search + 1)) | (pos > np.array([W, H]) + search), axis=1)
    at = np.where(far[:, None], np.clip(pos, half + 2, np.array([W, H]) - half - 3), pos) if far.any() else pos
    m = score(refs, q, Ainv, cur, cur_blur, at, half, t_c, lay, texture, blur_below, min_texture)
    m.pos, m.ok = pos, ok
    return m


class _LKMosaic:
    """Reference patches of points ``q`` (N, 2) of reference frames ``imgs[gid]``, each through its
    map ``Ainv`` (N, 2, 2) (current -> reference offsets), as tiles of images the size of the frame
    (OpenCV's LK wants two images of one size), aligned by pyramidal LK in the current frame; each
    group's tiles start on a row of their own (:class:`._tiles.Layout`). Each tile holds all the
    context that every pyramid level's window, derivatives and smoothing read, so no point's
    solution depends on which points share a mosaic or where its tile lies; points that do not fit
    one frame-sized image go to the next (padding the current frame would change how LK treats its
    edges). The pitch is a multiple of two per level, so a tile centre lies at the same sub-pixel
    place at every level."""

    def __init__(self, imgs: Mapping[int, np.ndarray], gid: np.ndarray, q: np.ndarray, Ainv: np.ndarray,
                 size: tuple[int, int], half: int, levels: int):
        H, W = size
        k = 2 ** levels
        r, self.p, self.cols = self.shape(W, half, levels)
        self.half, self.levels, self.r = half, levels, r
        self.per = self.cols * max(1, H // self.p)  # tiles per frame-sized image
        self.size = size
        self.layout = Layout.of(gid, len(q), self.cols)
        if len(q):
            mx, my = _tiles.maps(self.layout, q, r, Ainv, extra=k - 1)
            self.tiles = _tiles.remap(imgs, self.layout, mx, my)
        else:
            self.tiles = np.zeros((0, self.cols * self.p), np.uint8)

    @staticmethod
    def shape(W: int, half: int, levels: int) -> tuple[int, int, int]:
        """(tile radius, tile pitch, tiles a row) of the mosaic of a frame ``W`` pixels wide."""
        k = 2 ** levels
        # Context, pixels: the window plus a pixel for interpolation and one for the derivatives,
        # doubled at each level plus the pyramid's smoothing. Above full resolution the radius is
        # odd, so the coarse level reads each template between pixels (a 2x2 box filter): with
        # whole-pixel centres fr1_rpy's fastest chunk [48, 96) was tracked 0.87 -> 0.78, delta_avg
        # 0.714 -> 0.618.
        r = k * (half + 2) + 2 * (k - 1)
        if levels:
            r += 1 - r % 2
        return r, 2 * r + k, max(1, W // (2 * r + k))

    def centres(self, h: int) -> np.ndarray:
        """The centre (2h+1)^2 windows of the tiles as a (rows, 2h+1, cols, 2h+1) float32 stack."""
        return _centre(self.tiles.reshape(-1, self.p, self.cols, self.p), h, self.r).astype(np.float32)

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


def score(refs: Refs, q: np.ndarray, Ainv: np.ndarray, cur: np.ndarray, cur_blur: np.ndarray, pos: np.ndarray,
          half: int, t_c: np.ndarray, lay: Layout, texture: np.ndarray, blur_below: float = 1.0,
          min_texture: float = 0.0) -> Match:
    """The match (``ok`` all True) of templates ``t_c`` (a :func:`._tiles.mosaic` stack in layout
    ``lay`` of (2 half + 1)^2 tiles: the reference patches at ``q`` warped by the inverse of
    ``Ainv``, with ``texture`` (N,)) with ``cur`` at ``pos``. The blurred and the centre scores are
    computed only for templates with at least ``min_texture``, the blurred one only where the sharp
    score is below ``blur_below``: they are only read there (a textured point is judged covered
    when both its sharp and blurred scores are low; a texture-poor one by its mean and spread).
    Elsewhere both equal the sharp score. On fr1_rpy five in six scored points are texture-poor,
    and the blurred score was a quarter of the tracker's time."""
    n = len(q)
    w = _weights(half)
    cur_c = _tiles.mosaic(cur, lay, pos, half)
    (mt, st_), (mc, sc) = stats = _stats(t_c, w), _stats(cur_c, w)
    sharp = ncc(t_c, cur_c, w, stats)[lay.slot]
    blurred = sharp.copy()
    textured = texture >= min_texture
    low = np.flatnonzero((sharp < blur_below) & textured)
    if len(low):
        # Blurring then warping the reference equals warping then blurring for the mild maps used here.
        lb = Layout.of(refs.gid[low], len(low))
        t_b = _tiles.mosaic(refs.blur, lb, q[low], half + 2, Ainv[low])
        c_b = _tiles.mosaic(cur_blur, lb, pos[low], half + 2)
        blurred[low] = ncc(t_b, c_b, _weights(half + 2))[lb.slot]
    centre = sharp.copy()
    tx = np.flatnonzero(textured)
    if len(tx):
        k = lay.slot[tx]
        centre[tx] = ncc(_pick(_centre(t_c, CENTRE), k), _pick(_centre(cur_c, CENTRE), k), _weights(CENTRE))
    return Match(pos=np.asarray(pos, np.float32), ok=np.ones(n, bool), score=sharp, score_blur=blurred,
                 score_centre=centre, texture=texture, mean_change=np.abs(mc - mt)[lay.slot],
                 sd_rise=(sc - st_)[lay.slot])


def difference(ref: np.ndarray, q: np.ndarray, A: np.ndarray, cur: np.ndarray, pos: np.ndarray, half: int
               ) -> np.ndarray:
    """(N,) centre-weighted mean absolute grey difference between the reference patches at ``q``
    warped by ``A`` (reference -> current offsets) and ``cur`` at ``pos``."""
    return differences(ref, q, A, cur, [pos], half)[0]


def differences(ref: np.ndarray, q: np.ndarray, A: np.ndarray, cur: np.ndarray, places: list[np.ndarray],
                half: int) -> list[np.ndarray]:
    """:func:`difference` at each of ``places`` ((N, 2) each), the reference patches sampled once."""
    if not len(q):
        return [np.zeros(0, np.float32) for _ in places]
    lay = Layout.of(None, len(q))
    t = _tiles.mosaic(ref, lay, q, half, inverse(A))
    return [_wsum(np.abs(t - _tiles.mosaic(cur, lay, p, half)), _weights(half))[lay.slot] for p in places]


def side_score(refs: Mapping[int, np.ndarray], gid: np.ndarray, q: np.ndarray, A: np.ndarray, cur: np.ndarray,
               pos: np.ndarray, half: int) -> np.ndarray:
    """(N,) the best zero-normalised cross-correlation of the reference patches at ``q`` (of frames
    ``refs[gid]``) warped by ``A`` with ``cur`` at ``pos`` over the top, bottom, left and right halves
    of the window, each with the centre line (uniform weights): an occluding edge covers one side of
    a window, so the point shows while the other side still matches. Computed apart from
    :func:`score` for the few points that need it (for every textured point it was a twentieth of
    the tracker's time)."""
    if not len(q):
        return np.zeros(0, np.float32)
    lay = Layout.of(gid, len(q), cols=1)  # one tile a row
    a = _tiles.per_point(_tiles.mosaic(refs, lay, q, half, inverse(A)), lay)  # (N, S, S)
    b = _tiles.per_point(_tiles.mosaic(cur, lay, pos, half), lay)
    c = a.shape[1] // 2
    best = np.full(len(a), -1.0, np.float32)
    for rows, cols in ((slice(0, c + 1), slice(None)), (slice(c, None), slice(None)),
                       (slice(None), slice(0, c + 1)), (slice(None), slice(c, None))):
        x, y = (v[:, rows, cols].reshape(len(v), -1) for v in (a, b))
        x, y = x - x.mean(1, keepdims=True), y - y.mean(1, keepdims=True)
        r = (x * y).sum(1) / np.sqrt(np.maximum((x * x).sum(1) * (y * y).sum(1), 1e-6))
        best = np.maximum(best, r)
    return best


def search(ref_blurs: Mapping[int, np.ndarray], gid: np.ndarray, q: np.ndarray, A: np.ndarray,
           cur_blur: np.ndarray, pred: np.ndarray, half: int, radius: int, step: int = 2, exclude: int = 2
           ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Exhaustive NCC search (``cv2.matchTemplate``) of each warped reference patch (of frames
    ``ref_blurs[gid]``) within ``radius`` pixels of ``pred``, on the blurred images sampled every
    ``step`` pixels: the wide re-find of a point whose prediction is too far off for LK (after a
    long occlusion the prediction can be tens of pixels off). Returns (positions (N, 2), best score
    (N,), margin (N,)): the margin is the best score minus the best one more than ``exclude``
    samples away, so repeated texture (two equally good places) reads as ambiguous."""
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
    lay = Layout.of(gid, n, cols=1)  # one template a row, each group's rows together
    laid = np.empty_like(t_maps)
    laid[lay.slot] = t_maps
    s = 2 * k + 1
    tmpl = _tiles.remap(ref_blurs, lay, np.ascontiguousarray(laid[..., 0].reshape(-1, s)),
                        np.ascontiguousarray(laid[..., 1].reshape(-1, s))).reshape(n, s, s)[lay.slot]
    run = np.flatnonzero(~(tmpl.reshape(n, -1).std(axis=1) < 1e-3))  # a flat template matches nowhere
    if not len(run):
        return pos, best, margin
    r = np.stack([cv2.matchTemplate(tiles[i], tmpl[i], cv2.TM_CCOEFF_NORMED) for i in run])
    # Each point's best place (the first maximum in row-major order, as cv2.minMaxLoc finds it) and
    # the best score more than ``exclude`` samples away from it, for all points at once.
    h, w = r.shape[1:]
    at = r.reshape(len(run), -1).argmax(1)
    y, x = at // w, at % w
    b = r.reshape(len(run), -1)[np.arange(len(run)), at]
    near = (np.abs(np.arange(h)[None, :, None] - y[:, None, None]) <= exclude) & \
        (np.abs(np.arange(w)[None, None, :] - x[:, None, None]) <= exclude)
    best[run], margin[run] = b, b - np.where(near, np.float32(-1.0), r).reshape(len(run), -1).max(1)
    pos[run] = pred[run] + (np.stack([x, y], -1).astype(np.float32) - (m - k)) * step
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
