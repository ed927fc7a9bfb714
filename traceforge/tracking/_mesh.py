"""The query grid as a mesh, for :mod:`traceforge.tracking.flowlk`: where a point that did not pin
lies, and how its patch is warped, read from its nearest pinned grid neighbours on its motion
layer (:mod:`._layers`).

- :func:`motion_model` places a point by its layer's map plus its neighbours' residuals from that
  map (parallax, a non-planar object), and :func:`other_layer` asks the same of the layer most of
  its pinned neighbours are on, where that is not its own.
- :func:`mesh_affine` fits each point's affine map (reference offsets -> current offsets) to its
  neighbours, so templates follow rotation and foreshortening without chained Jacobians' drift.
"""

from __future__ import annotations

import numpy as np

from ..config import TrackConfig
from . import _layers
from ._state import State, layer_labels

# A hidden point is also searched for where the layer of most of its pinned grid neighbours puts it,
# when at least this fraction of its model_neighbours nearest is pinned on that layer.
OTHER_SUPPORT = 0.375


def affine_fit(x0: np.ndarray, x1: np.ndarray, w: np.ndarray, ridge: float) -> tuple[np.ndarray, np.ndarray]:
    """Weighted least squares ``x1 ~ M x0 + b`` per row set: x0, x1 (n, K, 2) centred on the point
    being predicted, w (n, K). A ridge pulls M towards the mean displacement's identity map when the
    neighbours are few or collinear. Returns (b (n, 2), M (n, 2, 2))."""
    X = np.concatenate([x0, np.ones(x0.shape[:2] + (1,))], -1)  # (n, K, 3)
    Xw = np.swapaxes(X * w[..., None], 1, 2)  # (n, 3, K)
    G, R = Xw @ X, Xw @ x1  # (n, 3, 3), (n, 3, 2)
    reg = ridge * np.einsum("nk->n", w)[:, None, None] * np.diag([1.0, 1.0, 0.0])[None]
    prior = np.zeros((1, 3, 2))
    prior[0, 0, 0] = prior[0, 1, 1] = 1.0
    sol = np.linalg.solve(G + reg + 1e-9 * np.eye(3)[None], R + reg @ prior)
    return sol[:, 2, :], np.transpose(sol[:, :2, :], (0, 2, 1))


def mesh_affine(c: TrackConfig, st: State, t: int, act: np.ndarray, qt, q) -> None:
    """Replace the chained affine maps by a fit, from the reference to frame t, to the nearest
    pinned points of the same reference frame and motion layer: chaining flow Jacobians drifts,
    the mesh does not, and a point on a turning box takes its map from the box, not the floor.
    One batched fit for the points of every grid and layer."""
    pinned = st.pinned(t, c.pinned_conf)
    lab = layer_labels(st)
    rows = act[np.all(np.isfinite(st.P[t, act]), 1)]
    if not len(rows):
        return
    key = qt * (int(lab.max()) + 1) + lab  # one key per (grid, layer)
    groups, inv = np.unique(key[rows], return_inverse=True)
    have, n = np.unique(key[pinned], return_counts=True)
    n_src = np.zeros(len(groups), np.int64)
    found = np.isin(groups, have)
    n_src[found] = n[np.searchsorted(have, groups[found])]
    for g in np.flatnonzero(n_src < 4):  # too few pinned neighbours: the layer's own map
        on = rows[inv == g]
        H = st.layers[int(qt[on[0]])].homography(int(lab[on[0]]), t)
        if H is not None:
            st.A[on] = _layers.jacobian(H, q[on].astype(np.float64))
    fit = n_src[inv] >= 4
    rows, inv = rows[fit], inv[fit]
    if not len(rows):
        return
    near, dn, valid = st.nearest(rows, pinned, lab, c.model_neighbours)  # a point does not explain itself
    med = _layers.medians(dn[valid], np.broadcast_to(inv[:, None], dn.shape)[valid], len(groups))
    x0 = q[near] - q[rows][:, None]
    x1 = st.P[t, near] - st.P[t, rows][:, None]
    w = np.where(valid, 1.0 / (dn + med[inv][:, None] + 1e-3), 0.0)
    for _ in range(2):
        b, m = affine_fit(x0, x1, w, c.model_ridge)
        res = np.linalg.norm(np.einsum("nij,nkj->nki", m, x0) + b[:, None] - x1, axis=-1)
        w = w / (1.0 + (res / c.model_outlier_px) ** 2)
    st.A[rows] = m.astype(np.float32)


def _robust(c: TrackConfig, w: np.ndarray, rn: np.ndarray) -> np.ndarray:
    """Weights ``w`` (n, k) of neighbours' residuals ``rn`` (n, k, 2), lowered where a residual is far
    from its neighbourhood's median: a neighbour mislabelled for a frame (it just started moving)
    disagrees with the rest."""
    dev = np.linalg.norm(rn - _layers.median(rn, axis=1)[:, None], axis=-1)
    return w / (1.0 + (dev / c.model_outlier_px) ** 2)


def motion_model(c: TrackConfig, gone: np.ndarray, st: State, t: int, qt: np.ndarray, q: np.ndarray,
                 labels: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Positions (n, 2), linear maps (n, 2, 2) and fit (n,: 0 carried on, 1 few inliers, 2 fitted)
    in frame t of points ``gone`` from their motion layer (``labels``, every point's: the
    layer a point is placed by, :func:`other_layer` asks for another) (:mod:`._layers`): the
    layer's homography reference -> t plus the residuals of the nearest points pinned in frame
    t on the same layer, interpolated (parallax, a non-planar object). NaN where the layer has
    no homography."""
    pred = np.full((len(gone), 2), np.nan, np.float32)
    M = np.tile(np.eye(2, dtype=np.float32), (len(gone), 1, 1))
    fitted = np.zeros(len(gone), np.int8)
    pinned = st.pinned(t, c.pinned_conf)
    # Every point's nearest pinned ones on its layer at once (a layer with fewer pinned points
    # than ``model_neighbours`` gives all of them: the first ``len(src)``, valid).
    near_all, d_all, _ = st.nearest(gone, pinned, labels, c.model_neighbours)
    by_k: dict[int, list] = {}  # neighbour count -> [(rows, weights, residuals)] of the groups to average
    for r in np.unique(qt[gone]):
        lay = st.layers[r]
        for lab in np.unique(labels[gone[qt[gone] == r]]):
            rows = np.flatnonzero((qt[gone] == r) & (labels[gone] == lab))
            H = lay.homography(int(lab), t)
            if H is None:
                continue
            fitted[rows] = 2 if int(lab) in lay.strong else int(int(lab) in lay.now)
            x = q[gone[rows]].astype(np.float64)
            pred[rows], M[rows] = lay.place(int(lab), H, q, gone[rows]), _layers.jacobian(H, x)
            mine = st.grids[int(r)]
            src = mine[pinned[mine] & (labels[mine] == lab)]
            if not len(src):
                continue
            k = min(c.model_neighbours, len(src))  # ``gone`` are not pinned, so all k are valid
            near, d = near_all[rows, :k], d_all[rows, :k]
            w = 1.0 / (d + c.model_reach_px) ** 2
            rn = st.P[t, near] - lay.place(int(lab), H, q, near.ravel()).reshape(near.shape + (2,))  # (n, k, 2)
            if int(lab) > 0 and k >= 3:
                # An object's affine map misplaces a face it was not fitted to (a turning box's
                # plain top, carried by its textured sides), and by a different amount along
                # the face: the residuals vary across the neighbourhood, so they are fitted
                # by an affine function of the reference offset and read at the point (the
                # synthetic box at chunk end 2.3 -> 1.0 px). Measured and dropped for the
                # static layer: fr1_rpy's fixed chunks at end 0.917 -> 0.884 (its parallax
                # and rolling shutter are not affine over a neighbourhood).
                x0 = (q[near] - q[gone[rows]][:, None]).astype(np.float64)
                b, _ = affine_fit(x0, rn + x0, _robust(c, w, rn), c.model_ridge)
                pred[rows] += b.astype(np.float32)
            else:  # the weighted mean residual, below for all such groups at once
                by_k.setdefault(k, []).append((rows, w, rn))
    # Row by row the same arithmetic as group by group (a few dozen groups a frame on a long chunk).
    for rows, w, rn in (map(np.concatenate, zip(*parts)) for parts in by_k.values()):
        w = _robust(c, w, rn)
        pred[rows] += np.einsum("nk,nki->ni", w, rn) / w.sum(1, keepdims=True)
    return pred, M, fitted


def other_layer(c: TrackConfig, idx: np.ndarray, st: State, t: int, qt: np.ndarray, q: np.ndarray,
                labels: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per point ``idx`` (hidden): the layer most of its pinned grid neighbours are on, where
    that is not its own (-1 elsewhere), and that layer's model place (n, 2) and map (n, 2, 2)
    there (NaN elsewhere). A point last pinned before its object had a layer of its own (the
    box starts to move, its layer is born frames later) keeps the static layer, and hidden it
    was placed where the box had been."""
    near = st.cand[idx, :c.model_neighbours]
    held = st.pinned(t, c.pinned_conf)[near]
    lab_n = np.where(held, labels[near], -1)
    other = np.full(len(idx), -1, np.int64)
    for lab in np.unique(lab_n[lab_n >= 0]):
        n = (lab_n == lab).sum(1)
        win = (n >= OTHER_SUPPORT * near.shape[1]) & (n > held.sum(1) / 2) & (labels[idx] != lab)
        other[win] = lab
    pred = np.full((len(idx), 2), np.nan, np.float32)
    M = np.tile(np.eye(2, dtype=np.float32), (len(idx), 1, 1))
    on = np.flatnonzero(other >= 0)
    if len(on):
        alt = labels.copy()
        alt[idx[on]] = other[on]
        pred[on], M[on], _ = motion_model(c, idx[on], st, t, qt, q, alt)
    return other, pred, M
