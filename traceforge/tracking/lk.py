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
            iters: int = 30, eps: float = 0.01) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One pyramidal LK call: points ``p`` (N, 2) of grey image ``a`` found in ``b`` (starting at
    ``guess`` when given) -> (positions (N, 2), status (N,) bool, patch error (N,))."""
    flags = 0
    nxt = None
    if guess is not None:
        flags |= cv2.OPTFLOW_USE_INITIAL_FLOW
        nxt = guess.reshape(-1, 1, 2).astype(np.float32).copy()
    out, st, err = cv2.calcOpticalFlowPyrLK(
        a, b, p.reshape(-1, 1, 2).astype(np.float32), nxt, winSize=(win, win), maxLevel=levels,
        criteria=(cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, iters, eps), flags=flags)
    return out.reshape(-1, 2), st.reshape(-1).astype(bool), err.reshape(-1)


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
        c = self.cfg
        uv, vis = self.track_range(gray_frames(clip), 0, len(clip.frames), queries,
                                   ref_refine=c.ref_refine)
        return Tracks(uv=uv, vis=vis, tracker="lk")

    def track_range(self, pyr: list, start: int, end: int, queries: np.ndarray, ref_refine: bool = True
                    ) -> tuple[np.ndarray, np.ndarray]:
        """Track ``queries`` of frame ``start`` through grey frames ``pyr[start:end]``
        -> uv (T, N, 2), vis (T, N)."""
        c = self.cfg
        pyr = pyr[start:end]
        T = len(pyr)
        H, W = pyr[0].shape[:2]
        N = len(queries)
        uv = np.full((T, N, 2), np.nan, dtype=np.float32)
        vis = np.zeros((T, N), dtype=bool)
        uv[0] = queries
        vis[0] = True
        alive = np.ones(N, dtype=bool)
        prev = queries.astype(np.float32)
        for t in range(1, T):
            idx = np.flatnonzero(alive)
            if len(idx) == 0:
                break
            fwd, st, _ = self._lk(pyr[t - 1], pyr[t], prev[idx])
            back, st_b, _ = self._lk(pyr[t], pyr[t - 1], fwd, guess=prev[idx])
            ok = st & st_b & (np.linalg.norm(back - prev[idx], axis=1) < c.fb_max_px)
            if ref_refine:
                # Chained frame-to-frame flow drifts; a final alignment against the reference patch
                # (started from the chained estimate, so it converges locally) removes the drift and
                # its patch error tells occlusion from appearance.
                ref, st_r, err = self._lk(pyr[0], pyr[t], queries[idx], guess=fwd, levels=0)
                shift = np.linalg.norm(ref - fwd, axis=1)
                good_ref = st_r & (shift < c.ref_max_shift_px)
                fwd = np.where(good_ref[:, None], ref, fwd)
                ok &= ~(st_r & (err > c.max_patch_error))
            inside = (fwd[:, 0] >= 0) & (fwd[:, 1] >= 0) & (fwd[:, 0] <= W - 1) & (fwd[:, 1] <= H - 1)
            ok &= inside & np.all(np.isfinite(fwd), axis=1)
            keep = idx[ok]
            uv[t, keep] = fwd[ok]
            vis[t, keep] = True
            alive[idx[~ok]] = False
            prev[idx] = np.where(ok[:, None], fwd, prev[idx])
        return uv, vis
