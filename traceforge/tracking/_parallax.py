"""Plane plus parallax of a grid's static layer, for :mod:`traceforge.tracking._layers`.

A homography maps one plane of the static scene exactly; a point off that plane is off the map by
its parallax, which points along the line to the epipole. In homogeneous coordinates
``x_t ~ H_t x + rho e_t``: the epipole term ``e_t`` (3,) is the frame's, shared by every static
point, and ``rho`` is the point's own (its depth relative to the plane), the same in every frame.
Linearised about the map's place ``p = H_t x`` (``w`` its homogeneous scale), the parallax is
``rho * G e_t`` with ``G = [I | -p] / w`` (2x3): exact for a sideways move (``e_t`` at infinity).

So a point's parallax is learned while it is pinned and carries it when it is hidden: a static box
under an orbiting camera, 4-26 px off the floor's homography, is placed by its own depth behind a
passing occluder, not by its neighbours on the floor. ``e_t`` is fitted in each frame to the pinned
points whose ``rho`` is known, ``rho`` by least squares over the frames a point was pinned in. The
first ``e_t`` (up to scale, which ``rho`` takes) is the direction all residual vectors point along,
once enough of them are clearly more than noise. A frame whose points off the plane are covered says
nothing of its ``e_t``: the last two fits are carried on at constant velocity.

A point places by its parallax only once it is known (:meth:`Parallax.rho`): fitted over enough
parallax, and explaining its residuals. A point that moves on its own before its object has a layer
(the synthetic box slides sideways, as the camera's parallax does), a false pin, or a rolling
shutter (fr1_rpy) fits worse. A camera at rest (the static layer's map is the identity) has none.
"""

from __future__ import annotations

import numpy as np

START_PX = 1.0  # residuals clearly above noise that can start the model ...
START_POINTS = 6  # ... when this many pinned static points have them
MIN_KNOWN = 6  # pinned points with a known parallax needed to fit a frame's epipole term
# A point's parallax places it once it was fitted over 2 frames or more, over at least KNOWN_GG
# (squared pixels of parallax per unit rho: the first epipole term has unit length, so about
# KNOWN_GG frames' worth of the first frame's parallax) and explains its residuals within FIT_PX
# (root mean square) and all but R2_LEFT of them. On the synthetic orbit, re-found 0.715 (without
# the model) -> 0.734 / 0.734 / 0.739 / 0.742 at KNOWN_GG 4 / 8 / 16 / 32 with FIT_PX 0.75 and no
# R2_LEFT test, 0.742 at FIT_PX 1.0 (0.739 at 1.5), 0.747 with R2_LEFT 0.15 (0.742 at 0.3).
KNOWN_GG = 32.0
FIT_PX = 1.0
R2_LEFT = 0.15
ROBUST_PX = 1.0  # residual scale of the epipole fit's robust weights
MAX_EXTRAPOLATE = 12  # frames the epipole term is carried on at constant velocity


def _place(H: np.ndarray, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Map places p = H x (n, 2) of ``x`` (n, 2), or (n, 3) homogeneous ``[u, v, 1]``, and their
    homogeneous scales w (n,)."""
    h = (x if x.shape[1] == 3 else np.concatenate([x, np.ones((len(x), 1))], 1)) @ H.T
    w = h[:, 2]
    return h[:, :2] / w[:, None], w


def _lin(H: np.ndarray, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Map place p = H x (n, 2) and the parallax Jacobian G = [I | -p] / w (n, 2, 3)."""
    p, w = _place(H, x)
    G = np.zeros((len(x), 2, 3))
    G[:, 0, 0] = G[:, 1, 1] = 1.0
    G[:, :, 2] = -p
    return p, G / w[:, None, None]


def _lin_along(H: np.ndarray, x: np.ndarray, e: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """:func:`_lin`'s map places p (n, 2) and its parallax Jacobian applied to the epipole
    term, ``G e`` (n, 2), without the (n, 2, 3) Jacobian (the same products and sums): a plane fit
    reads thousands of pixels a frame, and building G was a seventh of its time. ``x`` as for
    :func:`_place`."""
    p, w = _place(H, x)
    inv = 1.0 / w
    return p, np.stack([inv * e[0] + (-p[:, 0] / w) * e[2], inv * e[1] + (-p[:, 1] / w) * e[2]], 1)


def _start(r: np.ndarray, p: np.ndarray) -> np.ndarray | None:
    """Unit epipole term from residuals r (n, 2) at map places p: each residual lies on the line
    through its place towards the epipole, so ``cross(r, e12 - p e3) = 0`` (least squares)."""
    big = np.linalg.norm(r, axis=1) > START_PX
    if big.sum() < START_POINTS:
        return None
    r, p = r[big], p[big]
    A = np.stack([-r[:, 1], r[:, 0], r[:, 1] * p[:, 0] - r[:, 0] * p[:, 1]], 1)
    return np.linalg.svd(A / np.linalg.norm(r, axis=1, keepdims=True))[2][-1]


class Parallax:
    """Per point of a grid (N,): the least-squares sums of its parallax; the frame's epipole term."""

    def __init__(self, n: int):
        self._gr, self._gg, self._rr = np.zeros(n), np.zeros(n), np.zeros(n)  # sums of g.r, g.g, r.r
        self._n = np.zeros(n, np.int64)  # frames fitted
        self.e: np.ndarray | None = None  # this frame's epipole term, None: no parallax this frame
        self._fits: list[tuple[int, np.ndarray]] = []  # the last two frames' fitted terms
        self.plane = np.full(n, np.nan)  # parallax of the plain plane a point lies on (:mod:`._planes`)

    def rho(self, idx: np.ndarray, placing: bool = True) -> np.ndarray:
        """(len(idx),) each point's parallax, 0 where it is not known (:meth:`own`); to place a
        point, the parallax of the plain plane it lies on (:mod:`._planes`) where its own is not."""
        rho, ok = self.own(idx, placing)
        return np.where(ok, rho, np.nan_to_num(self.plane[idx]) if placing else 0.0)

    def own(self, idx: np.ndarray, placing: bool = True, explained: bool = True) -> tuple[np.ndarray, np.ndarray]:
        """Each point's own fitted parallax and whether it is known: to place a point, fitted over
        2 frames, KNOWN_GG and within FIT_PX and (``explained``) R2_LEFT; to fit an epipole term,
        over one frame and within FIT_PX. Without the R2_LEFT test a point on the plane is known
        too, its parallax 0 (:mod:`._planes`: a wall's foot on the floor)."""
        rho = self._gr[idx] / np.maximum(self._gg[idx], 1e-12)
        left = np.maximum(self._rr[idx] - rho * self._gr[idx], 0.0)  # squared residual of the fit
        ok = (self._n[idx] >= 1) & (left <= FIT_PX ** 2 * np.maximum(self._n[idx], 1))
        if placing:
            ok &= (self._n[idx] >= 2) & (self._gg[idx] >= KNOWN_GG)
            if explained:
                ok &= left <= R2_LEFT * self._rr[idx]
        return rho, ok

    def fitted(self, t: int) -> bool:
        """Whether frame t's epipole term was fitted to its points (not carried on)."""
        return bool(self._fits) and self._fits[-1][0] == t

    def update(self, t: int, H: np.ndarray, q: np.ndarray, p: np.ndarray, idx: np.ndarray) -> None:
        """Frame t's epipole term from the static layer's pinned points ``idx`` (at ``p[idx]``, map
        ``H`` reference -> t, ``q`` reference places), then their parallax sums. Where too few of
        them show parallax (an occluder covers the points off the plane) the last two fits are
        carried on at constant velocity, for at most MAX_EXTRAPOLATE frames."""
        self.e = None
        ph, G = _lin(H, q[idx].astype(np.float64))
        r = p[idx].astype(np.float64) - ph
        if not self._fits:
            e = _start(r, ph)
            if e is not None:
                self._add(idx, G, r, e)
                self._fits = [(t, e)]
            return
        rho = self.rho(idx, placing=False)
        known = rho != 0
        guess = self._carried(t)
        # The points that show parallax in this frame, or should: without them the frame says
        # nothing of its epipole term (the points off the plane are covered).
        shows = np.linalg.norm(r, axis=1) > START_PX
        if guess is not None:
            shows |= np.abs(rho) * np.linalg.norm(np.einsum("nij,j->ni", G, guess), axis=1) > START_PX
        if (known & shows).sum() < MIN_KNOWN:
            self.e = guess
            return
        e = self._fit(r, G * rho[:, None, None], known)
        self._add(idx, G, r, e)
        self._fits = (self._fits + [(t, e)])[-2:]
        self.e = e

    def _add(self, idx: np.ndarray, G: np.ndarray, r: np.ndarray, e: np.ndarray) -> None:
        """Add a fitted frame's residuals ``r`` of points ``idx`` to their sums."""
        g = np.einsum("nij,j->ni", G, e)
        self._gr[idx] += np.einsum("ni,ni->n", g, r)
        self._gg[idx] += np.einsum("ni,ni->n", g, g)
        self._rr[idx] += np.einsum("ni,ni->n", r, r)
        self._n[idx] += 1

    def _carried(self, t: int) -> np.ndarray | None:
        """The epipole term of frame t from the last fits at constant velocity, or None."""
        if not self._fits or t - self._fits[-1][0] > MAX_EXTRAPOLATE:
            return None
        t1, e1 = self._fits[-1]
        if len(self._fits) < 2:
            return e1
        t0, e0 = self._fits[0]
        return e1 + (e1 - e0) * (t - t1) / (t1 - t0)

    @staticmethod
    def _fit(r: np.ndarray, Gr: np.ndarray, known: np.ndarray) -> np.ndarray:
        """Robust least squares of ``r ~ Gr e`` (``Gr``: each point's parallax times G) over the
        points whose parallax is ``known``."""
        Gr, rk = Gr[known], r[known]
        w = np.ones(len(rk))
        for _ in range(3):
            A = np.einsum("n,nij,nik->jk", w, Gr, Gr)
            b = np.einsum("n,nij,ni->j", w, Gr, rk)
            e = np.linalg.solve(A + 1e-9 * np.eye(3), b)
            res = np.linalg.norm(rk - np.einsum("nij,j->ni", Gr, e), axis=1)
            w = 1.0 / (1.0 + (res / ROBUST_PX) ** 2)
        return e

    def shift(self, H: np.ndarray, q: np.ndarray, idx: np.ndarray) -> np.ndarray:
        """(len(idx), 2) parallax in this frame of points ``idx`` (reference places ``q[idx]``)
        off the static layer's map ``H``; zeros where it has none (or the frame has none)."""
        if self.e is None or not len(idx):
            return np.zeros((len(idx), 2))
        return self.rho(idx)[:, None] * _lin_along(H, q[idx].astype(np.float64), self.e)[1]
