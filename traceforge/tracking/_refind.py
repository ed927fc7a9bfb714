"""Finding a hidden point again, for :mod:`traceforge.tracking.flowlk`: the wide search for its
reference patch, and the two tests of a point whose window an edge still partly covers (its half
window's match, and how many of its neighbours on its layer are pinned)."""

from __future__ import annotations

import numpy as np

from ..config import TrackConfig
from . import _patch
from ._state import State


def surroundings_held(c: TrackConfig, st: State, t: int, idx: np.ndarray, labels: np.ndarray) -> np.ndarray:
    """Per point ``idx``: the fraction of its ``model_neighbours`` nearest points of the same grid
    and motion layer (``labels``, every point's) that are pinned in frame t (so far)."""
    pinned = st.pinned(t, c.pinned_conf)
    everyone = np.ones(len(labels), bool)
    ids, _, valid = st.nearest(idx, everyone, labels, c.model_neighbours)
    return (pinned[ids] & valid).sum(1) / np.maximum(valid.sum(1), 1)


def side_score(c: TrackConfig, fs, t, idx, qt, q, A, pos) -> np.ndarray:
    """:func:`._patch.side_score` of points ``idx`` at ``pos`` in frame t."""
    return _patch.side_score(fs.refs(qt[idx]).grey, qt[idx], q[idx], A, fs.grey(t), pos, c.half_window)


def at_place(c: TrackConfig, align, fs, t: int, idx: np.ndarray, qt: np.ndarray, q: np.ndarray, A: np.ndarray,
             pos: np.ndarray) -> np.ndarray:
    """Per hidden point ``idx``: does its centre window, or one half of its window, match its
    reference at ``pos`` itself, where its model places it? Its alignment can slide off a right
    place when part of its window is still covered, or lies outside the frame."""
    m = align(fs, t, idx, qt, q, A, pos, 0, 0)  # a search of 0 px: scored there, not aligned
    back = m.score_centre >= c.ncc_centre_back
    rest = np.flatnonzero(~back)
    back[rest] = side_score(c, fs, t, idx[rest], qt, q, A[rest], pos[rest]) >= c.ncc_side_back
    return back


def search(c: TrackConfig, align, fs, t: int, idx: np.ndarray, qt: np.ndarray, q: np.ndarray, pred: np.ndarray,
           A: np.ndarray, A_pin: np.ndarray, p_other: np.ndarray, A_other: np.ndarray
           ) -> tuple[_patch.Match, np.ndarray, np.ndarray]:
    """The wide re-find: an exhaustive search within ``refind_wide_px`` of ``pred`` for the
    reference patch warped by the motion model's map and by the point's last pinned map (a
    surface that turned while it was hidden), and around ``p_other`` (NaN where there is none:
    :func:`._mesh.other_layer`) for the patch warped by ``A_other``; then alignment at the best
    unambiguous place, at full resolution only: the search samples every 2 px, so the place is
    that near (a pyramid level cost a second full-frame LK set-up per frame; on fr1_rpy
    delta_avg 0.719 -> 0.720, on the synthetic scene visibility agreement 0.950 -> 0.951,
    re-found 0.680 -> 0.688). ``align``: the tracker's alignment of points grouped by reference
    frame. Returns the match, its maps and whether it was found around ``p_other``."""
    best = np.full(len(idx), -1.0, np.float32)
    pos, A_best = pred.copy(), A.copy()
    by_other = np.zeros(len(idx), bool)
    turned = np.abs(A_pin - A).max(axis=(1, 2)) > 0.05  # the last pinned map differs: try it too
    other = np.all(np.isfinite(p_other), 1)
    for P_try, A_try, rows, is_other in ((pred, A, np.ones(len(idx), bool), False), (pred, A_pin, turned, False),
                                         (p_other, A_other, other, True)):
        sel = np.flatnonzero(rows)
        g = qt[idx[sel]]
        p, score, margin = _patch.search(fs.refs(g).blur, g, q[idx[sel]], A_try[sel], fs.blurred(t), P_try[sel],
                                         c.half_window, c.refind_wide_px)
        score = np.where(margin >= c.refind_margin, score, -1.0)
        better = score > best[sel]
        best[sel[better]], pos[sel[better]], A_best[sel[better]] = score[better], p[better], A_try[sel[better]]
        by_other[sel[better]] = is_other
    m = align(fs, t, idx, qt, q, A_best, pos, 3, 0)
    m.ok &= best >= c.ncc_pin
    return m, A_best, by_other
