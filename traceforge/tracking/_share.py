"""Later query grids ride on the tracks already running through their frame (:mod:`.flowlk`).

A chunk's query grids are all laid on the same lattice, one every ``chunk.query_stride`` frames, and
each is tracked to the chunk's end: tracked alone, a chunk of L frames costs about L^2 / (2 stride)
grid-frames. But a later grid's point that lies where an earlier grid's point is seen in the same
frame is the same piece of the scene: tracking it again from there repeats the same work on the
same pixels. Such a point is *derived*: from its birth on, its state in each frame (position,
visibility, confidence, affine map) is its source's, moved by its offset from the source through
the source's affine map. Everything else about it (its grid's layers, the mesh that places its grid
neighbours) sees it as a point of its own grid; only the per-point work (alignment, re-finding,
the mesh fit) is not done for it.

A source is a point tracked by itself, visible in the birth frame, on its own grid's static layer
and not shown to move by its own patch, and held there by its own texture or by an exact static map
(a camera at rest: :func:`._looks.exact_grids`), within ``track.share_px`` of the new point. With a
camera at rest that is every background point of every later grid: only what moves, or what was
hidden when the earlier grids began, is tracked again. A hand-held camera leaves few earlier points
on the lattice, and most of its later grids are tracked by themselves.
"""

from __future__ import annotations

import numpy as np

from ._state import State


class Shared:
    """Which points are derived, from which source, and with what offset."""

    def __init__(self, N: int, share_px: float):
        self.px = float(share_px)
        self.src = np.full(N, -1, np.int64)  # each derived point's source; -1: tracked by itself
        self.off = np.zeros((N, 2), np.float32)  # its offset from the source, in the source's reference offsets
        self.inv_A = np.tile(np.eye(2, dtype=np.float32), (N, 1, 1))  # its source's map at birth, inverted

    @property
    def on(self) -> np.ndarray:
        """(N,) bool: the derived points."""
        return self.src >= 0

    def begin(self, st: State, t: int, new: np.ndarray, q: np.ndarray, qt: np.ndarray, labels: np.ndarray,
              held: np.ndarray) -> None:
        """Give each point of ``new`` (born in frame t at ``q[new]``, working pixels) the nearest
        source within ``share_px`` (see the module docstring); ``held`` (N,) marks the points held
        in frame t by their own texture or an exact static map."""
        if self.px <= 0 or not len(new):
            return
        P = st.P[t]
        ok = ((qt < t) & (self.src < 0) & st.vis[t] & held & (labels == 0) & ~st.moving
              & np.all(np.isfinite(P), 1))
        cand = np.flatnonzero(ok)
        if not len(cand):
            return
        d = np.linalg.norm(q[new, None, :].astype(np.float32) - P[cand][None], axis=-1)
        best = np.argmin(d, 1)
        take = d[np.arange(len(new)), best] <= self.px
        k, j = new[take], cand[best[take]]
        self.src[k] = j
        self.inv_A[k] = np.linalg.inv(st.A[j])
        self.off[k] = np.einsum("nij,nj->ni", self.inv_A[k], q[k] - P[j])

    def fill(self, st: State, t: int, qt: np.ndarray, maps: bool = True) -> None:
        """Copy frame t's state of every derived point born before t from its source; without
        ``maps`` only its place, visibility and confidence (what its grid's layer fits read, before
        the sources' maps are final: a later fill sets the rest)."""
        k = np.flatnonzero((self.src >= 0) & (qt < t))
        if not len(k):
            return
        j = self.src[k]
        st.P[t, k] = st.P[t, j] + np.einsum("nij,nj->ni", st.A[j], self.off[k])
        st.vis[t, k], st.conf[t, k] = st.vis[t, j], st.conf[t, j]
        if not maps:
            return
        st.A[k] = st.A[j] @ self.inv_A[k]
        st.A_pin[k] = st.A[k]
        st.last_seen[k[st.vis[t, k]]] = t
