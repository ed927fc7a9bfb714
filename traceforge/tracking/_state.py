"""Per-point tracking state of :mod:`traceforge.tracking.flowlk`: positions, visibility, confidence
and affine maps of every query point, each grid's motion layers, and each point's nearest grid
neighbours (sorted once: a grid does not move in its own reference frame)."""

from __future__ import annotations

import numpy as np

from . import _layers

NEAR_FIRST = 48  # a point's nearest neighbours looked through first for its allowed ones (State.nearest)


class State:
    """Per-point tracking state: positions (working pixels, kept while occluded as predictions),
    visibility, confidence and current affine map (reference offsets -> current offsets)."""

    def __init__(self, T: int, N: int):
        self.P = np.full((T, N, 2), np.nan, np.float32)
        self.vis = np.zeros((T, N), bool)
        self.conf = np.zeros((T, N), np.float32)
        self.A = np.tile(np.eye(2, dtype=np.float32), (N, 1, 1))
        self.A_pin = self.A.copy()  # each point's map when it was last pinned by its own texture
        self.layers: dict[int, _layers.Layers] = {}  # per query frame: the grid's motion layers
        self.anchor_fails: dict[int, int] = {}  # per grid: re-anchoring attempts failed in a row ...
        self.anchor_next: dict[int, int] = {}  # ... and the frame of its next attempt
        self.unfitted: dict[int, int] = {}  # per grid: frames in a row its static layer had no map
        self.moving = np.zeros(N, bool)  # a static-layer point whose own patch showed it moves (:mod:`._looks`)
        self.last_seen = np.zeros(N, np.int64)  # each point's last visible frame (its query frame at first)
        self.cand = np.zeros((N, 0), np.int64)  # (N, M) each point's nearest in its own grid, nearest first
        self.cand_d = np.zeros((N, 0))  # (N, M) their distances in the reference frame, pixels
        # (N, n - 1) int32 every other point of its grid, nearest first (the point itself pads a smaller
        # grid's rows): where the first M do not hold enough allowed ones (State.nearest)
        self._order = np.zeros((N, 0), np.int32)
        self._q = np.zeros((N, 2))  # each point's position in its reference frame
        # Each grid's points (indices, ascending) by query frame, in query frame order: a grid's
        # loop picks them, not a mask of all N points (about 20 grids of 400 on a long chunk).
        self.grids: dict[int, np.ndarray] = {}

    def pinned(self, t: int, at_least: float) -> np.ndarray:
        """(N,) the points visible in frame t and held there by their own texture (``conf`` at
        least ``at_least``, :attr:`traceforge.config.TrackConfig.pinned_conf`)."""
        return self.vis[t] & (self.conf[t] >= at_least)

    def sort_neighbours(self, q: np.ndarray, qt: np.ndarray) -> None:
        """Sort every point's ``NEAR_FIRST`` nearest neighbours in its own grid once: the grid does not
        move in its reference frame, so a frame mostly picks the allowed ones from these lists
        (:meth:`nearest`; a partial sort of every point against every other, every frame, was a fifth
        of the time with many grids)."""
        N = len(qt)
        full = max(0, max((int((qt == r).sum()) for r in np.unique(qt)), default=1) - 1)
        M = min(NEAR_FIRST, full)
        self.cand = np.repeat(np.arange(N)[:, None], M, 1)
        self.cand_d = np.full((N, M), np.inf)
        self._order = np.repeat(np.arange(N, dtype=np.int32)[:, None], full, 1)
        x_last = None
        for r in np.unique(qt):
            idx = np.flatnonzero(qt == r)
            x = q[idx].astype(np.float64)
            # The pipeline lays the same grid at every query frame: its order is sorted once.
            if x_last is None or not np.array_equal(x, x_last):
                D = np.linalg.norm(x[None] - x[:, None], axis=-1)
                np.fill_diagonal(D, np.inf)
                # Nearest first; among equally near ones (the grid is regular) the later one in the
                # grid. Any tie-break is arbitrary and the figures move with it: their spread over
                # random ones is in the tracking tests' comments.
                later = np.broadcast_to(-np.arange(len(D)), D.shape)
                order = np.lexsort((later, D), axis=1)[:, :-1]  # self (inf) last, dropped
                d = np.take_along_axis(D, order, 1)
                x_last = x
            m = min(M, order.shape[1])
            self.cand[idx, :m], self.cand_d[idx, :m] = idx[order[:, :m]], d[:, :m]
            self._order[idx, :order.shape[1]] = idx[order]
            self._q[idx], self.grids[int(r)] = x, idx

    def nearest(self, rows: np.ndarray, allowed: np.ndarray, label: np.ndarray, k: int
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The ``k`` nearest points to each of ``rows`` among those of its own grid that are
        ``allowed`` ((N,) bool) and share its ``label`` ((N,) int), by distance in the grid's
        reference frame; never the point itself. Returns (ids, distances, valid), each (n, k); where
        fewer than k qualify, the rest are invalid, name the point itself and lie at infinity."""
        rows = np.asarray(rows, np.int64)
        ids = np.repeat(rows[:, None], k, 1)
        dist = np.full(ids.shape, np.inf)
        valid = np.zeros(ids.shape, bool)
        c = self.cand[rows]
        hit = allowed[c] & (label[c] == label[rows][:, None]) & (c != rows[:, None])
        enough = hit.sum(1) >= k
        if k and enough.any():  # exactly k within the first M: row-major order keeps them nearest first
            h = hit[enough]
            col = np.nonzero(h & (np.cumsum(h, 1) <= k))[1].reshape(-1, k)
            e = np.flatnonzero(enough)
            ids[e], dist[e], valid[e] = (np.take_along_axis(c[e], col, 1),
                                         np.take_along_axis(self.cand_d[rows[e]], col, 1), True)
        few = np.flatnonzero(~enough)  # too few within the first M: the first k qualifying of the whole grid
        if k and len(few):
            r = rows[few]
            c = self._order[r]
            hit = allowed[c] & (label[c] == label[r][:, None]) & (c != r[:, None])
            rank = np.cumsum(hit, 1) - 1
            i, col = np.nonzero(hit & (rank < k))
            j = c[i, col]
            # The distances as the sorted lists have them (the same arithmetic on the same places).
            ids[few[i], rank[i, col]] = j
            dist[few[i], rank[i, col]] = np.linalg.norm(self._q[j] - self._q[r[i]], axis=-1)
            valid[few[i], rank[i, col]] = True
        return ids, dist, valid


def layer_labels(st: "State") -> np.ndarray:
    """Every point's motion-layer label (N,) in its own grid's layers."""
    out = np.empty(len(st.last_seen), np.int64)
    for r, idx in st.grids.items():
        out[idx] = st.layers[r].label[idx]
    return out
