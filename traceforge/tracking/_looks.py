"""Where a point that did not pin belongs, judged by its own patch (:mod:`traceforge.tracking.flowlk`).

A point that does not pin (texture-poor, blurred, hidden) is placed by its motion layer's map plus
the residuals of its nearest pinned neighbours on that layer. Two things go wrong there, and both
are settled by comparing the point's reference patch with the frame at the candidate places
(:func:`._patch.difference` on the blurred images): the place where it matches clearly better
(:data:`CLEARLY`) wins.

- **Which layer** (:func:`follow_looks`). A texture-poor face of an object that moves (a box's plain
  top) has nothing to pin it, and its flow is dragged by the floor around it, so it stayed on the
  static layer and was left behind: with a static camera the synthetic box's points ended 33 px
  off (median), 6.5 px once such points move to the layer whose map shows their patch. A layer
  far from the point (a pole that passes in front of a plain wall) is no candidate: at least
  :data:`SUPPORT` of its nearest grid neighbours must be on it already.
- **Static points stay put** (:func:`hold_still`). The neighbours' residuals carry parallax, a
  rolling shutter and an object that moves before it has its own layer (the box's top rides with
  its textured sides). But people filmed by a static camera (non-rigid, slow at first: no layer of
  their own) leave their pinned points on the static layer, and the plain floor and walls beside
  them were dragged along: on ``pstudio.mp4`` 24 % of one chunk's uncovered background pairs ended
  more than 1 px from where they started (3 % now). So where the static layer's map is exact (its
  pinned points' median residual under :data:`EXACT_PX`), a static point is placed by the map
  alone unless its patch shows that it moves with its neighbours. That verdict is kept until its
  patch says the opposite, or the map's place shows the reference itself (:data:`STILL_GREY`): a
  plain surface looks alike at both places most of the time.
"""

from __future__ import annotations

import numpy as np

from . import _layers, _patch
from ._state import State

# One place matches clearly better: the mean absolute grey difference (blurred, centre-weighted) of
# the other is above CLEARLY[0] times its own plus CLEARLY[1] grey levels (plain patches differ by
# tenths of a grey level; 1.5 instead of 1.2 gave the same figures for the layers, 2 cost pstudio).
CLEARLY = (1.2, 0.2)
# The static layer's map is exact below this median residual of its pinned points: a camera at rest
# (pstudio.mp4 0.09-0.31 px, 10th-90th percentile of its frames; the synthetic orbit 0.05-0.15 px,
# exact up to the scene's parallax) and not a hand-held one under a rolling shutter (fr1_rpy
# 0.69-2.49 px, whose figures do not move at 0.6 or 0.7).
EXACT_PX = 0.6
APART_PX = 1.0  # the neighbours' place and the map's differ by more than this: a choice to make
# The map's place shows the reference itself: its difference is under this many grey levels (the
# blurred frames' noise is under one; pstudio.mp4's worst chunk within 1 px 0.957 -> 0.966 at 1,
# 0.972 at 2, 0.975 at 3; the synthetic scenes and 03_blocks.mp4 do not move).
STILL_GREY = 2.0
SUPPORT = 3 / 8  # of a point's 8 nearest grid neighbours, on a layer it may move to


def _clearly_worse(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Where difference ``a`` is clearly worse than ``b`` (:data:`CLEARLY`)."""
    return a > CLEARLY[0] * b + CLEARLY[1]


def follow_looks(fs, t: int, r: int, idx: np.ndarray, q: np.ndarray, st: State, half: int) -> None:
    """Move texture-poor points ``idx`` of grid r, in view a frame ago, to the layer fitted in frame
    t whose map shows their patch clearly better than their own layer's map does, where at least
    :data:`SUPPORT` of their nearest grid neighbours are on that layer."""
    lay = st.layers[r]
    if len(lay.now) < 2 or not len(idx) or not st.cand.shape[1]:
        return
    labs = np.array(sorted(lay.now))
    ref, cur = fs.blurred(r), fs.blurred(t)
    x = q[idx].astype(np.float64)
    d = np.stack([_patch.difference(ref, q[idx], _layers.jacobian(lay.now[lab], x), cur,
                                    lay.place(lab, lay.now[lab], q, idx), half) for lab in labs])
    cols = np.arange(len(idx))
    best = d.argmin(0)
    own = _layers.own_row(d, labs, lay.label[idx], -np.inf)  # own layer not fitted: stay
    near = lay.label[st.cand[idx, :8]] == labs[best][:, None]
    move = (labs[best] != lay.label[idx]) & _clearly_worse(own, d[best, cols]) & (near.mean(1) >= SUPPORT)
    lay.label[idx[move]] = labs[best[move]]


def exact_grids(st: State, t: int, q: np.ndarray, labels: np.ndarray, pinned: np.ndarray) -> set[int]:
    """The grids (query frames) whose static layer's map is exact in frame t: fitted, and its
    ``pinned`` ((N,) bool) points' median residual under :data:`EXACT_PX` (at least 8 of them)."""
    sel = pinned & (labels == 0)
    grids, src, base = [], [], []  # the grids to test, their pinned static points, their maps' places
    for r in (r for r in st.grids if r < t):
        H = st.layers[r].now.get(0)
        mine = st.grids[r][sel[st.grids[r]]]
        if H is not None and len(mine) >= 8:
            grids.append(r)
            src.append(mine)
            base.append(st.layers[r].place(0, H, q, mine))
    if not grids:
        return set()
    # The residuals' medians of every grid at once (row by row the same arithmetic).
    res = np.linalg.norm(st.P[t, np.concatenate(src)] - np.concatenate(base), axis=1)
    med = _layers.medians(res, np.repeat(np.arange(len(grids)), [len(x) for x in src]), len(grids))
    return {r for r, m in zip(grids, med) if m < EXACT_PX}


def hold_still(fs, t: int, k: np.ndarray, qt: np.ndarray, q: np.ndarray, st: State, labels: np.ndarray,
               pos: np.ndarray, free: np.ndarray, A: np.ndarray, exact: set[int], half: int) -> None:
    """Place the static-layer points ``k`` (rows ``free``: placed by their layer's model at ``pos``
    with maps ``A``) by the layer's map alone where that map is ``exact`` (:func:`exact_grids`)
    and the point's own patch does not show that it moves with its neighbours. Updates ``pos`` in
    place and each point's verdict ``st.moving``."""
    static = np.flatnonzero(free & (labels[k] == 0) & np.all(np.isfinite(pos), 1))  # a grid's moves only its own
    for r in sorted(exact & set(np.unique(qt[k]).tolist())):
        lay = st.layers[r]
        rows = static[qt[k[static]] == r]
        base = lay.place(0, lay.now[0], q, k[rows])
        apart = np.linalg.norm(pos[rows] - base, axis=1) > APART_PX
        rows, base = rows[apart], base[apart]
        if not len(rows):
            continue
        ref, cur = fs.blurred(r), fs.blurred(t)
        d_model, d_map = _patch.differences(ref, q[k[rows]], A[rows], cur, [pos[rows], base], half)
        ids = k[rows]
        # The verdict holds while both places look alike (a plain face that moves looks like itself
        # at both), but not where the map's place shows the reference itself and the model's does
        # not clearly beat it: plain floor beside pstudio.mp4's people, shown "moving" once by a
        # passing shadow, was carried 2-17 px off for the rest of the chunk.
        show = _clearly_worse(d_map, d_model)
        back_home = (d_map < STILL_GREY) & ~show
        st.moving[ids] = (st.moving[ids] | show) & ~_clearly_worse(d_model, d_map) & ~back_home
        still = ~st.moving[ids]
        pos[rows[still]] = base[still]
