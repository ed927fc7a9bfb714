"""Motion layers of one query grid, for :mod:`traceforge.tracking.flowlk`.

A grid over a scene with a moving object moves as a few layers: the camera's motion of the static
scene, and each object's own. One map per layer (reference frame -> frame t) is fitted by RANSAC to
the layer's points pinned in frame t: a homography for layer 0, the static scene (exact for camera
rotation and for a plane; the identity where that explains it about as well, a camera at rest,
whose homography fitted to noise bent a pixel off near the frame's edges), an affine map for an
object's layer. An object is small and seldom one plane (a box shows two or three faces): a
homography's projective terms fitted to its few points threw its hidden or mislabelled points tens
of pixels off, and which points had pinned decided how far (the synthetic scene's box at chunk end
over random tie-breaks of the mesh's neighbours: 3.0-13.9 px with a homography, 6.7-7.0 px with an
affine map).

Every point keeps the layer it was last explained by, so a point that is hidden or lost is predicted
by *its own* layer, not by whatever surrounds it now (a box behind a passing pole keeps sliding with
the box, not with the pole or the floor). A layer with no pinned point in frame t (an object wholly
covered) is extrapolated from its last two fits at constant velocity. Layer 0 is where every point
starts; pinned points that no layer explains and that agree among themselves on a map of their own
start a new layer. That happens frames after the object began to move (its motion must be clearly
its own), so the new layer adopts the static-layer points around it that stopped pinning in
between, where their last pinned position moved with it (:meth:`Layers.adopt`).
"""

from __future__ import annotations

import cv2
import numpy as np

from ._parallax import Parallax

NEW_LAYER = 3.0  # unexplained points start a layer when this many outlier scales off every layer
RATIO = 0.8  # Lowe's ratio test of a feature match (:func:`feature_homography`)
ANCHOR_ITERS = 300  # RANSAC iterations of a feature homography: enough at a third of the matches agreeing
MAX_EXTRAPOLATE = 12  # frames a covered layer is carried at constant velocity, then held
# A point joins a layer started after it stopped pinning when this fraction of its 8 nearest grid
# neighbours are in that layer's region (:meth:`Layers.adopt`): the synthetic static-camera box
# (two of its points) 6.1 -> 0.6 px at chunk end; at 3/8 neither joined.
ADOPT_SUPPORT = 0.25
REGION_STEPS = 1.5  # points hang together within this many grid steps (:func:`_one_region`)
# The static layer's map is the identity where that explains its inliers within this much of their
# homography's median residual (:func:`_at_rest`): on pstudio.mp4 0.05, 0.1 and 0.2 px give the
# same figures.
AT_REST_PX = 0.1


def median(v: np.ndarray, axis: int = 0):
    """``np.median`` of float values ``v`` along ``axis``, the same values bit for bit (the middle
    one, or the mean of the two middle ones in their own precision, a zero's sign as its sum gives
    it; NaN where the values hold one) without its fixed cost: about 80 us a call, and the layers,
    the exact-map test and the motion model take medians per grid and frame (thousands a chunk)."""
    v = np.asarray(v)
    n = v.shape[axis]
    if n == 0:
        return np.median(v, axis=axis)
    part = np.partition(v, sorted({(n - 1) // 2, n // 2, n - 1}), axis=axis)
    lo = np.take(part, (n - 1) // 2, axis=axis) + 0.0
    m = lo if n % 2 else (lo + np.take(part, n // 2, axis=axis)) / 2
    nan = np.isnan(np.take(part, n - 1, axis=axis))
    if np.ndim(m) == 0:
        return v.dtype.type(np.nan) if nan else m
    m[nan] = np.nan
    return m


def medians(v: np.ndarray, g: np.ndarray, n: int) -> np.ndarray:
    """(n,) :func:`median` of the values ``v`` (m,) of each group ``g`` (m,: 0 .. n - 1), in their
    dtype, NaN for an empty group: one row sort for the groups (grids, layers) of a frame, not a
    call each."""
    m = np.bincount(g, minlength=n)
    out = np.full(n, np.nan, v.dtype)
    if not len(v):
        return out
    o = np.argsort(g, kind="stable")
    lo = np.concatenate([[0], np.cumsum(m)[:-1]])
    rows = np.full((n, m.max()), np.inf, v.dtype)  # each group's values on a row, sorted, inf after them
    rows[g[o], np.arange(len(v)) - lo[g[o]]] = v[o]
    rows.sort(axis=1)
    has = np.flatnonzero(m > 0)
    k = m[has]
    a = rows[has, (k - 1) // 2] + 0.0
    mid = np.where(k % 2 == 1, a, (a + rows[has, k // 2]) / 2)
    out[has] = np.where(np.bincount(g, np.isnan(v), n)[has] > 0, np.nan, mid)
    return out


def _at_identity(H: np.ndarray, x: np.ndarray) -> bool:
    """Whether H is the identity (a camera at rest, :func:`_at_rest`) and the points x finite: then
    the products below are exact (x * 1 + y * 0 + 1 * 0, divided by 1) and their results known."""
    return bool((H == _EYE).all() and np.isfinite(x).all())


_EYE = np.eye(3)


def apply(H: np.ndarray, x: np.ndarray) -> np.ndarray:
    """Points x (n, 2) through homography (or affine map) H -> (n, 2) float32."""
    if _at_identity(H, x):  # + 0.0: the sum's zero sign, as the product gives it
        return (np.asarray(x, np.float64) + 0.0).astype(np.float32)
    p = np.concatenate([x, np.ones((len(x), 1))], 1) @ H.T
    return (p[:, :2] / p[:, 2:]).astype(np.float32)


def jacobian(H: np.ndarray, x: np.ndarray) -> np.ndarray:
    """(n, 2, 2) derivative of the homography at points x: the local affine change of a patch."""
    if _at_identity(H, x):
        return np.tile(np.eye(2, dtype=np.float32), (len(x), 1, 1))
    p = np.concatenate([x, np.ones((len(x), 1))], 1) @ H.T
    w = p[:, 2, None, None]
    J = H[None, :2, :2] / w - (p[:, :2, None] / w) * H[None, 2:3, :2] / w
    return J.astype(np.float32)


def own_row(d: np.ndarray, labs: np.ndarray, label: np.ndarray, missing: float) -> np.ndarray:
    """Per point (column of ``d`` (len(labs), n), one row per layer ``labs``, sorted): its value in
    the row of its own layer ``label`` (n,), or ``missing`` where that layer has no row."""
    i = np.minimum(np.searchsorted(labs, label), len(labs) - 1)
    return np.where(labs[i] == label, d[i, np.arange(len(label))], missing)


def _at_rest(H: np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """The identity where it explains the static layer's inliers ``x`` -> ``y`` (n, 2) about as well
    as their homography ``H`` (a camera at rest): the homography's eight parameters fitted to noise
    and a few mislabelled points bend it by a pixel near the frame's edges."""
    r_h = median(np.linalg.norm(apply(H, x.astype(np.float64)) - y, axis=1))
    r_i = median(np.linalg.norm(x - y, axis=1))
    return np.eye(3) if r_i <= r_h + AT_REST_PX else H


def _one_region(x: np.ndarray, step: float) -> np.ndarray:
    """(n,) bool: the points of ``x`` (n, 2) in the largest group of them that hang together, each
    within REGION_STEPS grid steps (``step`` pixels) of another."""
    if len(x) < 2:
        return np.ones(len(x), bool)
    A = np.linalg.norm(x[:, None] - x[None], axis=-1) <= REGION_STEPS * step
    comp = -np.ones(len(x), np.int64)
    for i in range(len(x)):
        if comp[i] >= 0:
            continue
        comp[i], todo = i, [i]
        while todo:
            j = todo.pop()
            nb = np.flatnonzero(A[j] & (comp < 0))
            comp[nb] = i
            todo.extend(nb.tolist())
    big = np.bincount(comp).argmax()
    return comp == big


class Layers:
    """Layer labels of the points of one query grid and each layer's map history (3x3 matrices)."""

    def __init__(self, n: int, min_points: int = 8, outlier_px: float = 3.0):
        self.label = np.zeros(n, np.int64)
        self._wants = np.full(n, -1, np.int64)  # the layer each point's flow last preferred (-1: its own) ...
        self._wanted_at = np.full(n, -2, np.int64)  # ... and in which frame
        self.min_points, self.outlier_px = min_points, outlier_px
        self._fits: dict[int, list[tuple[int, np.ndarray]]] = {}  # label -> [(t, H)], last two
        self._next = 1
        self.now: dict[int, np.ndarray] = {}  # label -> H fitted in the current frame
        self.strong: set[int] = set()  # labels fitted in the current frame from min_points inliers or more
        self.born: int | None = None  # the layer started in the current frame, if any
        self.parallax = Parallax(n)  # the static layer's points off its homography (:mod:`._parallax`)
        self.planes = None  # its plain regions' planes (:class:`._planes.Planes`), made on first use

    def fit(self, t: int, q: np.ndarray, p: np.ndarray, pinned: np.ndarray) -> None:
        """Fit each layer to its points ``pinned`` (indices) at positions ``p`` in frame t, move
        pinned points to the layer that explains them, and start a layer from the unexplained."""
        self.now, self.strong, self.born = {}, set(), None
        for lab in np.unique(self.label[pinned]):
            mem = pinned[self.label[pinned] == lab]
            if len(mem) >= self.min_points:
                fit = self._ransac(q[mem], p[mem], affine=int(lab) > 0)
                if fit is not None and int(lab) == 0:
                    fit = (_at_rest(fit[0], q[mem][fit[1]], p[mem][fit[1]]), fit[1])
                if fit is not None:
                    self.now[int(lab)] = fit[0]
                    if fit[1].sum() >= self.min_points:
                        self.strong.add(int(lab))
        self.parallax.e = None
        if 0 in self.now and not np.array_equal(self.now[0], np.eye(3)):  # at rest: no parallax
            self.parallax.update(t, self.now[0], q, p, pinned[self.label[pinned] == 0])
        if self.now:
            labs = np.array(sorted(self.now))
            res = np.stack([np.linalg.norm(self.place(lab, self.now[lab], q, pinned) - p[pinned], axis=1)
                            for lab in labs])
            best = res.argmin(0)
            r_best = res[best, np.arange(len(pinned))]
            ok = r_best < self.outlier_px
            self.label[pinned[ok]] = labs[best[ok]]
            # A new layer needs motion clearly its own: parallax and a rolling shutter leave a static
            # scene's points a few pixels off one homography, which is no reason to split it.
            rest = pinned[r_best >= NEW_LAYER * self.outlier_px]
        else:
            rest = pinned
        if len(rest) >= self.min_points:
            fit = self._ransac(q[rest], p[rest], affine=True)
            if fit is not None and fit[1].sum() >= self.min_points:
                self.label[rest[fit[1]]] = self._next
                self.now[self._next] = fit[0]
                self.strong.add(self._next)
                self.born = self._next
                self._next += 1
        for lab, H in self.now.items():
            self._record(lab, t, H)

    def adopt(self, lab: int, mine: np.ndarray, q: np.ndarray, P: np.ndarray, held: np.ndarray, t: int,
              frames: int, near: np.ndarray, step: float) -> None:
        """Move to layer ``lab``, started in frame t, the static-layer points of this grid
        (``mine`` (N,) bool) that are not pinned in frame t, lie near the layer (:data:`ADOPT_SUPPORT`
        of their ``near`` (N, 8) nearest grid neighbours in its region; ``step``: the grid's
        spacing, pixels), and whose last pinned position within ``frames`` frames (``P`` (T, N, 2)
        positions, ``held`` (T, N) pinned) that layer's members explain and the static layer's do
        not, each fitted in that frame. A layer starts only once its motion is clearly its own,
        frames after its object began to move; a point of it that stopped pinning in between (blur,
        an edge, a hand) kept the static layer, and was placed where its object had been."""
        mem = np.flatnonzero(self.label == lab)
        mem = mem[_one_region(q[mem], step)]  # not a far group RANSAC let in with it
        region = np.zeros(len(self.label), bool)
        region[mem] = True
        cand = np.flatnonzero(mine & (self.label == 0) & ~held[t])
        cand = cand[region[near[cand]].mean(1) >= ADOPT_SUPPORT]
        a = max(0, t - frames)
        h = held[a:t, cand]
        seen = h.any(0)
        last = a + len(h) - 1 - np.argmax(h[::-1], 0)
        for tl in np.unique(last[seen]):
            c = cand[seen & (last == tl)]
            new = mem[held[tl, mem]]
            static = np.setdiff1d(np.flatnonzero(mine & (self.label == 0) & held[tl]), c)
            if len(new) < 4 or len(static) < self.min_points:
                continue
            f_new = self._ransac(q[new], P[tl, new], affine=True)
            f_static = self._ransac(q[static], P[tl, static], affine=False)
            if f_new is None or f_static is None:
                continue
            x = q[c].astype(np.float64)
            r_new = np.linalg.norm(apply(f_new[0], x) - P[tl, c], axis=1)
            r_static = np.linalg.norm(apply(f_static[0], x) - P[tl, c], axis=1)
            self.label[c[(r_new < self.outlier_px) & (r_static > r_new + self.outlier_px)]] = lab

    def place(self, lab: int, H: np.ndarray, q: np.ndarray, idx: np.ndarray) -> np.ndarray:
        """(len(idx), 2) where layer ``lab``'s map ``H`` of this frame puts points ``idx``: on the
        static layer plus each point's own parallax (:mod:`._parallax`), where the frame has one."""
        x = apply(H, q[idx].astype(np.float64))
        return x + self.parallax.shift(H, q, idx).astype(np.float32) if lab == 0 else x

    def anchor(self, lab: int, t: int, H: np.ndarray) -> None:
        """Take ``H``, measured another way (:func:`feature_homography`), as the map of layer
        ``lab`` in frame t, where its own pinned points were too few to fit one."""
        self.now[lab] = H
        self.strong.add(lab)
        self._record(lab, t, H)

    def _record(self, lab: int, t: int, H: np.ndarray) -> None:
        """Keep layer ``lab``'s last two maps, the history :meth:`homography` extrapolates from."""
        self._fits[lab] = (self._fits.get(lab, []) + [(t, H)])[-2:]

    def follow_flow(self, idx: np.ndarray, q: np.ndarray, flow_pos: np.ndarray, t: int) -> None:
        """Move points ``idx`` that did not pin (texture-poor, blurred) to the layer that the dense
        flow says they move with (``flow_pos`` (n, 2), frame t), when it beats their own layer by
        more than the outlier scale: a plain face of a box that starts to move has no texture to
        be explained by, but its flow moves with the box."""
        if len(self.now) < 2 or not len(idx):
            return
        labs = np.array(sorted(self.now))
        d = np.stack([np.linalg.norm(self.place(lab, self.now[lab], q, idx) - flow_pos, axis=1) for lab in labs])
        own = own_row(d, labs, self.label[idx], np.inf)
        best = d.argmin(0)
        want = np.where(d[best, np.arange(len(idx))] < own - self.outlier_px, labs[best], -1)
        # Two frames in a row: a single frame's flow is dragged by an occluder's edge, and a point
        # that left its object's layer for one bad frame is lost with it.
        move = (want >= 0) & (want == self._wants[idx]) & (self._wanted_at[idx] == t - 1)
        self._wants[idx], self._wanted_at[idx] = want, t
        self.label[idx[move]] = want[move]

    def homography(self, lab: int, t: int) -> np.ndarray | None:
        """Layer ``lab``'s homography reference -> frame t: this frame's fit, else its last fits
        carried on at constant velocity (at most :data:`MAX_EXTRAPOLATE` frames), else None."""
        if lab in self.now:
            return self.now[lab]
        fits = self._fits.get(lab)
        if not fits:
            return None
        t1, H1 = fits[-1]
        if len(fits) < 2:
            return H1
        t0, H0 = fits[0]
        k = min(t, t1 + MAX_EXTRAPOLATE) - t1
        if (t1 - t0) != 1 or k <= 0:
            return H1
        step = H1 @ np.linalg.inv(H0)  # frame t-1 -> t in image coordinates
        return np.linalg.matrix_power(step, k) @ H1

    def _ransac(self, x: np.ndarray, y: np.ndarray, affine: bool) -> tuple[np.ndarray, np.ndarray] | None:
        """RANSAC homography (or ``affine`` map, as a 3x3 matrix) x -> y and its inlier mask, or None
        below 4 inliers. An existing layer is fitted from as few as 4 (a blurred frame pins few
        points): a rough map places hidden points better than none (fr1_rpy: occlusion accuracy 0.94
        against 0.88 with at least 8)."""
        x, y = x.astype(np.float64), y.astype(np.float64)
        if affine:
            M, inl = cv2.estimateAffine2D(x, y, method=cv2.RANSAC, ransacReprojThreshold=self.outlier_px)
            H = None if M is None else np.vstack([M, [0.0, 0.0, 1.0]])
        else:
            H, inl = cv2.findHomography(x, y, cv2.RANSAC, self.outlier_px)
        if H is None or inl.sum() < 4:
            return None
        return H, inl.ravel() > 0


def feature_homography(xa: np.ndarray, da: np.ndarray | None, xb: np.ndarray, db: np.ndarray | None,
                       ransac_px: float, min_inliers: int) -> np.ndarray | None:
    """RANSAC homography a -> b from binary features (keypoints (n, 2), descriptors) matched by
    Hamming distance with Lowe's ratio test, or None below ``min_inliers`` agreeing matches."""
    if da is None or db is None or len(da) < min_inliers or len(db) < 2:
        return None
    knn = cv2.BFMatcher(cv2.NORM_HAMMING).knnMatch(da, db, k=2)
    good = [m[0] for m in knn if len(m) == 2 and m[0].distance < RATIO * m[1].distance]
    if len(good) < min_inliers:
        return None
    a = xa[[m.queryIdx for m in good]].astype(np.float64)
    b = xb[[m.trainIdx for m in good]].astype(np.float64)
    H, inl = cv2.findHomography(a, b, cv2.RANSAC, ransac_px, maxIters=ANCHOR_ITERS)
    if H is None or inl.sum() < min_inliers:
        return None
    return H
