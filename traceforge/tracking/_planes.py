"""Texture-poor planes of a grid's static layer: a plain wall's parallax, read off its edges.

A point in the middle of a plain wall has nothing of its own to pin, and its parallax off the
static layer's homography (:mod:`._parallax`) cannot be learned the way a textured point's is. But
the wall is a plane, so the parallax of every point on it is one affine function of where it lies
in the reference frame, ``rho(x) = a . [u, v, 1]`` (the wall's homography is ``H_t + e_t a^T``),
and ``a`` is the same in every frame. The wall's edges (its foot on the floor, its creases with the
walls beside it, the outline of what stands in front of it) fix ``a``: the region and a margin of
:data:`MARGIN` pixels around it are aligned to each frame whose epipole term was fitted, by
Gauss-Newton on ``a`` over the frames seen so far (each frame's quadratic kept at its last
linearisation). The plain pixels count too: a plane that moves the wall too far puts them on the
wall beside it or on a box in front, where the edge pixels alone let it overshoot (the synthetic
wall's parallax 1.8 times its true size with the edges alone, 1.1 with the whole region).

The fit follows ``a`` from the grid's reference frame on, while the parallax is still small: a fit
started frames later, from ``a = 0``, fell into a wrong minimum three times too steep. A region is
a connected part of the reference frame whose grey gradient is below :data:`PLAIN`, holding
:data:`MIN_POINTS` grid points or more. Its points take the plane's parallax where their own is not
known, once the plane is certain (:data:`SE_PX`) and meets the textured points around it where
their own parallax puts them (:meth:`Planes._rim_agrees`: a wall's plane meets the floor at its
foot). Without that test planes fitted to fr1_rpy's plain desk, under a rolling shutter and little
parallax, moved points up to 90 px (delta_avg 0.718 -> 0.699). A region most of whose points moved
to another layer (a moving object's plain face) is not fitted.
"""

from __future__ import annotations

import cv2
import numpy as np

from ._parallax import Parallax, _lin_along

PLAIN = 2.0  # grey levels a pixel (gradient of the blurred reference) below which a pixel is plain
MARGIN = 3  # pixels around a region its fit reads (its edges); 2-5 give the same figures
MIN_POINTS = 2  # grid points a region needs to be fitted (the synthetic plain box's front face holds 2)
MAX_PIXELS = 4000  # pixels of a region and its margin read a frame (evenly thinned beyond)
ROBUST = 8.0  # grey levels: residual scale of the fit's robust weights (an occluder crossing an edge)
ITERS = 3  # Gauss-Newton steps a frame
MIN_FRAMES = 3  # frames fitted before a plane places its points ...
SE_PX = 0.5  # ... and the standard error of its parallax at its points, pixels in this frame, ...
RIM_STEPS = 1.5  # ... and where its rim (grid points within this many grid steps of it) ...
MIN_RIM = 3  # ... has this many points of known parallax ...
RIM_PX = 1.0  # ... the plane extended to them agrees with theirs (median, pixels in this frame)
INSET = 4.0  # pixels a plain region ends short of its edges, about
NORM = 100.0  # pixels: the scale of u, v in the fit (conditioning)
RIDGE = 1e-9 * np.eye(3)  # keeps a region's normal equations solvable before its edges say anything


def gradient(img: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(gx, gy) float32 grey levels per pixel of ``img``."""
    f = img.astype(np.float32)
    return cv2.Sobel(f, cv2.CV_32F, 1, 0) / 8.0, cv2.Sobel(f, cv2.CV_32F, 0, 1) / 8.0


def stack(img: np.ndarray) -> np.ndarray:
    """(H, W, 3) float32: ``img`` and its :func:`gradient`, sampled together by the fit."""
    return cv2.merge([img.astype(np.float32), *gradient(img)])


class _Region:
    """One plain region: the pixels its fit reads (n, 2) and their reference values, its grid
    points, its rim's grid points and where each meets it; its fit so far."""

    def __init__(self, xy: np.ndarray, ref: np.ndarray, points: np.ndarray, rim: np.ndarray, meet: np.ndarray,
                 xq: np.ndarray):
        self.xy, self.ref, self.points, self.rim = xy, ref, points, rim
        self.meet = np.c_[meet / NORM, np.ones(len(meet))]  # where each rim point meets the region
        self.xt = np.c_[xy / NORM, np.ones(len(xy))]
        self.xh = np.c_[xy, np.ones(len(xy))]  # homogeneous pixels (_lin_along)
        self.xq = np.c_[xq, np.ones(len(xq))]  # its grid points' reference places, homogeneous ...
        self.xp = np.c_[xq / NORM, np.ones(len(xq))]  # ... and as fit coordinates
        self.A, self.b = np.zeros((3, 3)), np.zeros(3)  # the frames' quadratics: A a = b
        self.a = np.zeros(3)
        self.frames = 0
        self.sigma2 = 0.0


class Planes:
    """The plain regions of one grid's reference frame and their fitted planes' parallax."""

    def __init__(self, ref_blur: np.ndarray, q: np.ndarray, mine: np.ndarray):
        self.q = q
        gx, gy = gradient(ref_blur)
        mag = np.hypot(gx, gy)
        plain = cv2.morphologyEx((mag < PLAIN).astype(np.uint8), cv2.MORPH_OPEN, np.ones((5, 5), np.uint8))
        n_comp, comp, box, _ = cv2.connectedComponentsWithStats(plain)
        h, w = plain.shape
        idx = np.flatnonzero(mine)
        ui = np.clip(np.rint(q[idx, 0]).astype(int), 0, w - 1)
        vi = np.clip(np.rint(q[idx, 1]).astype(int), 0, h - 1)
        at = comp[vi, ui]
        self.regions: list[_Region] = []
        kernel = np.ones((2 * MARGIN + 1, 2 * MARGIN + 1), np.uint8)
        ref = ref_blur.astype(np.float32)
        rim_px = RIM_STEPS * np.sqrt(h * w / max(len(idx), 1))  # the grid's spacing, about
        pad = int(np.ceil(max(rim_px, MARGIN))) + 2
        for c in np.unique(at[at > 0]):
            points = idx[at == c]
            if len(points) < MIN_POINTS:
                continue
            # Each region's images are cut to its box plus the rim's reach: whole-frame images per
            # region were most of the set-up's time (fr1_rpy's first frame has 16 regions).
            x0, y0, bw, bh = box[c, :4]
            u0, v0 = max(x0 - pad, 0), max(y0 - pad, 0)
            u1, v1 = min(x0 + bw + pad, w), min(y0 + bh + pad, h)
            mask = (comp[v0:v1, u0:u1] == c).astype(np.uint8)
            band = cv2.dilate(mask, kernel).astype(bool)
            v, u = np.nonzero(band)
            if len(u) < 3:
                continue
            keep = slice(None, None, max(1, -(-len(u) // MAX_PIXELS)))
            u, v = u[keep] + u0, v[keep] + v0
            near_box = (ui >= u0) & (ui < u1) & (vi >= v0) & (vi < v1)
            away = np.full(len(idx), np.inf, np.float32)
            away[near_box] = cv2.distanceTransform(1 - mask, cv2.DIST_L2, 3)[vi[near_box] - v0, ui[near_box] - u0]
            rim = idx[(at != c) & (away <= rim_px)]
            inner = cv2.erode(mask, np.ones((3, 3), np.uint8)).astype(bool)
            edge = (np.argwhere(mask.astype(bool) & ~inner)[:, ::-1] + [u0, v0]).astype(np.float64)  # (u, v)
            near = np.argmin(((q[rim, None] - edge[None]) ** 2).sum(-1), axis=1)
            self.regions.append(_Region(np.c_[u, v].astype(np.float64), ref[v, u], points, rim, edge[near],
                                        q[points].astype(np.float64)))

    def update(self, cur: np.ndarray, H: np.ndarray, par: Parallax, label: np.ndarray) -> None:
        """Fit each region's plane to frame t (``cur`` (H, W, 3) float32: the blurred frame and its
        gradient, :func:`stack`; static map ``H``, the parallax model ``par`` with this frame's
        epipole term) and write its parallax into ``par.plane`` at its points: NaN where the plane
        is not certain."""
        e, rho_out = par.e, par.plane
        for reg in self.regions:
            static = label[reg.points] == 0
            rho_out[reg.points[~static]] = np.nan
            if static.mean() < 0.5:
                rho_out[reg.points] = np.nan
                continue
            self._fit(reg, cur, H, e)
            sure = reg.frames >= MIN_FRAMES and self._certain(reg, H, e) and self._rim_agrees(reg, H, par)
            rho_out[reg.points[static]] = (reg.xp @ reg.a)[static] if sure else np.nan

    @staticmethod
    def _fit(reg: _Region, cur: np.ndarray, H: np.ndarray, e: np.ndarray) -> None:
        """Gauss-Newton steps of ``reg.a`` with this frame added to the frames before it."""
        ph, g = _lin_along(H, reg.xh, e)
        g0, g1 = g[:, 0].copy(), g[:, 1].copy()
        for _ in range(ITERS):
            a_lin = reg.a.copy()
            pos = (ph + (reg.xt @ a_lin)[:, None] * g).astype(np.float32)
            val, dx, dy = cv2.remap(cur, pos[:, :1], pos[:, 1:], cv2.INTER_LINEAR, borderValue=np.nan
                                    ).reshape(-1, 3).T  # the frame and its gradient, in one pass
            r = val - reg.ref
            ok = np.isfinite(r)  # outside the frame
            r = np.where(ok, r, 0.0)
            wt = np.where(ok, 1.0 / (1.0 + (r / ROBUST) ** 2), 0.0)
            J = np.where(ok, dx * g0 + dy * g1, 0.0)[:, None] * reg.xt
            wJ = wt[:, None] * J
            A = wJ.T @ J
            b = A @ a_lin - wJ.T @ r
            reg.a = np.linalg.solve(reg.A + A + RIDGE, reg.b + b)
        reg.A += A
        reg.b += b
        reg.frames += 1
        reg.sigma2 = float(np.sum(wt * r ** 2) / max(np.sum(wt), 1.0))

    @staticmethod
    def _certain(reg: _Region, H: np.ndarray, e: np.ndarray) -> bool:
        """Whether the standard error of the plane's parallax shift at each of its points is within
        SE_PX in this frame."""
        cov = np.linalg.inv(reg.A + RIDGE) * reg.sigma2
        se_rho = np.sqrt(np.maximum(np.einsum("ni,ij,nj->n", reg.xp, cov, reg.xp), 0.0))
        return bool(np.all(se_rho * np.linalg.norm(_lin_along(H, reg.xq, e)[1], axis=1) <= SE_PX))

    def _rim_agrees(self, reg: _Region, H: np.ndarray, par: Parallax) -> bool:
        """Whether the plane, extended to the region's rim, meets enough of the rim's points of
        known parallax where they are: a wall's plane meets the floor at its foot. A fit to noise
        or to a rolling shutter (fr1_rpy's desk, whose points' own parallax is seldom known) does
        not."""
        rho, known = par.own(reg.rim, explained=False)
        if known.sum() < MIN_RIM:
            return False
        g = np.linalg.norm(_lin_along(H, self.q[reg.rim[known]].astype(np.float64), par.e)[1], axis=1)
        plane = reg.meet[known] @ reg.a
        # The plain region ends a few pixels short of its edge (the blur, the opening): the plane
        # may change by its slope over that much before it meets its rim.
        slack = INSET * np.linalg.norm(reg.a[:2]) / NORM
        return float(np.median(np.maximum(np.abs(plane - rho[known]) - slack, 0.0) * g)) <= RIM_PX


def follow(lay, fs, r: int, t: int, q: np.ndarray, mine: np.ndarray) -> None:
    """Fit the plain planes of grid ``r``'s layers ``lay`` (:class:`._layers.Layers`) to frame t,
    where its static layer's epipole term was fitted in this frame (not carried on)."""
    par = lay.parallax
    if par.e is None or not par.fitted(t) or 0 not in lay.now:
        return
    if lay.planes is None:
        lay.planes = Planes(fs.blurred(r), q, mine)
    lay.planes.update(fs.planes_stack(t), lay.now[0], par, lay.label)
