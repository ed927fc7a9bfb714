"""OpenCV pyramidal Lucas-Kanade tracker with a forward-backward check."""

from __future__ import annotations

import cv2
import numpy as np

from ..config import Config
from ..registry import TRACKERS
from ..types import Clip, Tracks


def gray_frames(clip: Clip) -> list[np.ndarray]:
    """Grey frames, converted once per clip and shared by every stage that tracks.

    (OpenCV's Python binding cannot take prebuilt pyramids, so only the conversion is shared.)
    """
    if "gray" not in clip.cache:
        clip.cache["gray"] = [cv2.cvtColor(f, cv2.COLOR_RGB2GRAY) for f in clip.frames]
    return clip.cache["gray"]


def lk_step(a: np.ndarray, b: np.ndarray, p: np.ndarray, win: int, levels: int, guess: np.ndarray | None = None,
            iters: int = 30, eps: float = 0.01, min_eig: float | None = None
            ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One pyramidal LK call: points ``p`` (N, 2) of grey image ``a`` found in ``b`` (starting at
    ``guess`` when given) -> (positions (N, 2), status (N,) bool, patch error (N,)). ``min_eig``:
    OpenCV's ``minEigThreshold`` (a point on too flat a patch fails); None keeps OpenCV's default."""
    flags = 0
    nxt = None
    if guess is not None:
        flags |= cv2.OPTFLOW_USE_INITIAL_FLOW
        nxt = guess.reshape(-1, 1, 2).astype(np.float32).copy()
    extra = {} if min_eig is None else {"minEigThreshold": min_eig}
    out, st, err = cv2.calcOpticalFlowPyrLK(
        a, b, p.reshape(-1, 1, 2).astype(np.float32), nxt, winSize=(win, win), maxLevel=levels,
        criteria=(cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, iters, eps), flags=flags, **extra)
    return out.reshape(-1, 2), st.reshape(-1).astype(bool), err.reshape(-1)


def lk_fb(a: np.ndarray, b: np.ndarray, p: np.ndarray, win: int, levels: int, fb_max_px: float,
          back_from_p: bool = True, **kw) -> tuple[np.ndarray, np.ndarray]:
    """Points ``p`` (N, 2) of ``a`` found in ``b``, forward-backward checked -> (positions (N, 2), ok (N,)):
    a point is kept when both LK calls converge and tracking it back lands within ``fb_max_px`` of
    where it started. ``back_from_p`` starts the backward search at ``p`` (else at the forward
    position); ``kw`` goes to :func:`lk_step` (stopping criteria, ``min_eig``)."""
    fwd, st, _ = lk_step(a, b, p, win, levels, **kw)
    back, st_b, _ = lk_step(b, a, fwd, win, levels, guess=p if back_from_p else None, **kw)
    return fwd, st & st_b & (np.linalg.norm(back - p, axis=1) < fb_max_px)


@TRACKERS.register("lk", auto_priority=100)
class LKTracker:
    """OpenCV pyramidal Lucas-Kanade, forward-backward checked, re-anchored; a point dies at its first miss."""

    def __init__(self, cfg: Config):
        self.cfg = cfg.track

    def _lk(self, a, b, p: np.ndarray, guess: np.ndarray | None = None, levels: int | None = None
            ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        c = self.cfg
        return lk_step(a, b, p, c.lk_window, c.lk_levels if levels is None else levels, guess)

    def track(self, clip: Clip, queries: np.ndarray) -> Tracks:
        """``queries`` (N, 2) points of frame 0, or (N, 3) rows ``(t, u, v)`` of frame t of the clip."""
        c = self.cfg
        starts, q = split_queries(queries, len(clip.frames))
        uv, vis = self.track_range(gray_frames(clip), 0, len(clip.frames), q, ref_refine=c.ref_refine,
                                   starts=starts)
        return Tracks(uv=uv, vis=vis, tracker="lk")

    def track_range(self, pyr: list, start: int, end: int, queries: np.ndarray, ref_refine: bool = True,
                    starts: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Track ``queries`` through grey frames ``pyr[start:end]`` -> uv (T, N, 2), vis (T, N).

        Point i starts in frame ``start + starts[i]`` (default: frame ``start``); before it, its uv is
        NaN and vis False. All live points are tracked together, one LK call per frame pair, so the
        pyramids of a frame are built once however many query frames there are.
        """
        pyr = pyr[start:end]
        T = len(pyr)
        H, W = pyr[0].shape[:2]
        N = len(queries)
        starts = np.zeros(N, int) if starts is None else np.asarray(starts, int)
        queries = np.asarray(queries, np.float32)
        uv = np.full((T, N, 2), np.nan, dtype=np.float32)
        vis = np.zeros((T, N), dtype=bool)
        first = starts == 0
        uv[0, first] = queries[first]
        vis[0, first] = True
        alive = first.copy()
        prev = queries.copy()
        for t in range(1, T):
            idx = np.flatnonzero(alive)
            if len(idx):
                self._step(pyr, t, idx, starts, queries, prev, uv, vis, alive, ref_refine, W, H)
            new = starts == t  # points whose query frame is t join from here
            uv[t, new] = queries[new]
            vis[t, new] = True
            alive |= new
        return uv, vis

    def _step(self, pyr, t, idx, starts, queries, prev, uv, vis, alive, ref_refine, W, H) -> None:
        """Advance the live points ``idx`` from frame t-1 to t (updates the arrays in place)."""
        c = self.cfg
        fwd, ok = lk_fb(pyr[t - 1], pyr[t], prev[idx], c.lk_window, c.lk_levels, c.fb_max_px)
        if ref_refine:
            # Chained frame-to-frame flow drifts; a final alignment against each point's own query
            # patch (started from the chained estimate, so it converges locally) removes the drift
            # and its patch error tells occlusion from appearance.
            for s0 in np.unique(starts[idx]):
                g = starts[idx] == s0
                ref, st_r, err = self._lk(pyr[s0], pyr[t], queries[idx[g]], guess=fwd[g], levels=0)
                good_ref = st_r & (np.linalg.norm(ref - fwd[g], axis=1) < c.ref_max_shift_px)
                fwd[g] = np.where(good_ref[:, None], ref, fwd[g])
                ok[g] &= ~(st_r & (err > c.max_patch_error))
        inside = (fwd[:, 0] >= 0) & (fwd[:, 1] >= 0) & (fwd[:, 0] <= W - 1) & (fwd[:, 1] <= H - 1)
        ok &= inside & np.all(np.isfinite(fwd), axis=1)
        keep = idx[ok]
        uv[t, keep] = fwd[ok]
        vis[t, keep] = True
        alive[idx[~ok]] = False
        prev[idx] = np.where(ok[:, None], fwd, prev[idx])


def split_queries(queries: np.ndarray, T: int) -> tuple[np.ndarray, np.ndarray]:
    """Query rows -> (start frame (N,) int, uv (N, 2)): (N, 2) rows are points of frame 0, (N, 3) rows
    are ``(t, u, v)``. A start outside ``[0, T)`` or a non-integer one is an error."""
    q = np.asarray(queries, np.float64)
    if q.ndim != 2 or q.shape[1] not in (2, 3):
        raise ValueError(f"queries must be (N, 2) (u, v) or (N, 3) (t, u, v), got shape {q.shape}")
    if q.shape[1] == 2:
        return np.zeros(len(q), int), q.astype(np.float32)
    t = q[:, 0]
    if np.any(t != np.round(t)) or np.any(t < 0) or np.any(t >= T):
        raise ValueError(f"query frames must be whole frame indices in [0, {T}), got {np.unique(t)[:5]}")
    return t.astype(int), q[:, 1:].astype(np.float32)
