"""Event chunking: cut a video where something moves that the camera's own motion does not explain.

Two passes, so a video is never held in memory (see :func:`traceforge.pipeline.process_input`):

1. The **motion pass** (:class:`MotionMeter`, :func:`motion_signal`) streams over every frame once,
   keeping only a few small grey images: each frame is shrunk to ``work_size`` (long side) and compared
   with the frame ``step_s`` earlier. Lucas-Kanade flow is measured at a grid of points
   (forward-backward checked, flat texture dropped) and the camera's motion is fitted twice with
   RANSAC: a homography (exact for camera rotation and for distant or planar scenes) and a
   fundamental matrix (any static scene, parallax included). A point *moves on its own* when

   * its flow misses the homography by more than ``residual_px``, **and**
   * it either misses the epipolar geometry by more than ``epipolar_px``, or its homography miss is
     larger than ``parallax_ratio`` times the frame's median flow.

   The second clause is what keeps parallax out: a static point off the homography's plane is still
   on its epipolar line, and its parallax is a fraction of the image motion the camera causes. An
   object that moves along the epipolar lines (e.g. sideways while the camera also translates
   sideways) is indistinguishable from a static one at another depth in two views; it is caught by
   the magnitude clause when it moves faster than the camera makes the scene move, and missed
   otherwise. With a static camera the median flow is ~0, so every homography miss counts.
   The per-frame signal is the fraction of tracked points that move on their own.

   Its cost is Lucas-Kanade's: a point around which no pixel changed is tracked on the finest
   pyramid level only (:func:`grid_flow`; the same chunks), and above ``pair_fps``, when set, only
   every other (or n-th) pair is measured, each still ``step_s`` apart (:class:`MotionMeter`).

2. **Intervals** (:func:`find_events`): the signal is smoothed with a running median and thresholded
   with hysteresis (``high`` to start, ``low`` to continue); events closer than ``merge_gap_s`` merge,
   shorter than ``min_event_s`` are dropped; each is padded with ``pad_s`` of still context (the
   chunk's reference frame is then the still frame before the motion), widened to ``min_chunk_s``
   and, when longer than ``max_chunk_s``, split at its quietest moments into overlapping pieces.

The chunks then go to the streaming clip assembler (:func:`traceforge.chunking.iter_clips`) on a
second pass over the source.

Frame ``t`` of the signal describes the change from frame ``t - k`` to frame ``t`` (``k`` the step in
frames): an object that moves between frames ``a - 1`` and ``b - 1`` (the half-open interval
``[a, b)`` of :class:`~traceforge.synthetic.scene.SceneSpec`) is active at ``[a, b)``, and its chunk
(before padding) is ``[a - k, b)``, which starts on the last still frame.
"""

from __future__ import annotations

import logging
from collections import deque
from collections.abc import Iterable
from dataclasses import dataclass, field
from typing import Any

import cv2
import numpy as np

from ..config import ChunkConfig, EventConfig
from ..tracking.lk import lk_fb
from ..types import Chunk, Frame

log = logging.getLogger(__name__)


def step_frames(cfg: EventConfig, fps: float) -> int:
    """Frames between the two frames of each compared pair (at least 1)."""
    return max(1, int(round(cfg.step_s * fps)))


def pair_stride(cfg: EventConfig, fps: float) -> int:
    """Frames between measured pairs: about ``fps / pair_fps`` (at least 1; every frame when 0)."""
    return max(1, int(round(fps / cfg.pair_fps))) if cfg.pair_fps > 0 else 1


def _frames(seconds: float, fps: float, minimum: int = 0) -> int:
    return max(minimum, int(round(seconds * fps)))


@dataclass
class PairMotion:
    """The motion measured between two frames."""

    moving_frac: float  # fraction of tracked points that move on their own
    n_points: int  # tracked points
    median_flow: float  # px at the working resolution
    model: str  # what explained the camera: "homography+epipolar", "homography", "translation", "none"


def _grid(w: int, h: int, step: int) -> np.ndarray:
    xs = np.arange(step / 2, w - 1, step)
    ys = np.arange(step / 2, h - 1, step)
    u, v = np.meshgrid(xs, ys)
    return np.stack([u.ravel(), v.ravel()], axis=1).astype(np.float32)


def epipolar_distance(F: np.ndarray, p: np.ndarray, q: np.ndarray) -> np.ndarray:
    """First-order geometric (Sampson) distance, pixels, of correspondences p -> q from ``F``."""
    x1 = np.c_[p, np.ones(len(p))]
    x2 = np.c_[q, np.ones(len(q))]
    l2 = x1 @ F.T  # epipolar lines in the second image
    l1 = x2 @ F  # ... and in the first
    num = np.abs(np.sum(x2 * l2, axis=1))
    den = np.sqrt(l2[:, 0] ** 2 + l2[:, 1] ** 2 + l1[:, 0] ** 2 + l1[:, 1] ** 2)
    return num / np.maximum(den, 1e-12)


LK_WINDOW, LK_LEVELS = 15, 3  # a coarse level's window reaches 15 * 2**level px: 120 px at the top


def grid_flow(a: np.ndarray, b: np.ndarray, p: np.ndarray, cfg: EventConfig) -> tuple[np.ndarray, np.ndarray]:
    """Points ``p`` of ``a`` found in ``b``, forward-backward checked -> (positions, ok).

    A point around which no pixel changed (by more than ``still_diff`` within ``still_reach_px``) is
    tracked on the finest level only: it has nothing to find on the coarse ones, and they are three
    quarters of its work (with a camera at rest 40-50% of the points of the shared real clips, a
    fifth of the pair's CPU). LK treats each point by itself, so the other points' answers are those
    of one call with all.
    """
    kw = dict(back_from_p=False, iters=20, eps=0.03, min_eig=cfg.min_eig)
    r = cfg.still_reach_px
    if r <= 0:
        return lk_fb(a, b, p, LK_WINDOW, LK_LEVELS, cfg.fb_max_px, **kw)
    changed = (cv2.absdiff(a, b) > cfg.still_diff).astype(np.uint8)
    changed = cv2.dilate(changed, cv2.getStructuringElement(cv2.MORPH_RECT, (2 * r + 1, 2 * r + 1)))
    pi = np.round(p).astype(np.intp)
    busy = changed[pi[:, 1], pi[:, 0]] > 0
    q, ok = np.empty_like(p), np.zeros(len(p), bool)
    for sel, levels in ((busy, LK_LEVELS), (~busy, 0)):
        if sel.any():
            q[sel], ok[sel] = lk_fb(a, b, p[sel], LK_WINDOW, levels, cfg.fb_max_px, **kw)
    return q, ok


def pair_motion(a: np.ndarray, b: np.ndarray, cfg: EventConfig) -> PairMotion:
    """Motion between grey images ``a`` and ``b`` (same size) that the camera does not explain."""
    h, w = a.shape
    p = _grid(w, h, cfg.grid_step)
    q, ok = grid_flow(a, b, p, cfg)
    ok &= np.all(np.isfinite(q), axis=1)
    p, q = p[ok], q[ok]
    n = len(p)
    if n < max(cfg.min_points, 8):
        return PairMotion(0.0, n, 0.0, "none")
    flow = np.linalg.norm(q - p, axis=1)
    median_flow = float(np.median(flow))
    model = "homography"
    H, _ = cv2.findHomography(p, q, cv2.RANSAC, cfg.ransac_px)
    if H is None or not np.all(np.isfinite(H)):
        r_h = np.linalg.norm((q - p) - np.median(q - p, axis=0), axis=1)
        model = "translation"
    else:
        r_h = np.linalg.norm(q - cv2.perspectiveTransform(p.reshape(-1, 1, 2), H).reshape(-1, 2), axis=1)
    r_f = np.full(n, np.inf)
    if n >= 15:
        F, _ = cv2.findFundamentalMat(p, q, cv2.FM_RANSAC, cfg.ransac_px, 0.99)
        if F is not None and F.shape == (3, 3) and np.all(np.isfinite(F)):
            r_f = epipolar_distance(F, p, q)
            model += "+epipolar"
    moving = (r_h > cfg.residual_px) & ((r_f > cfg.epipolar_px) | (r_h > cfg.parallax_ratio * median_flow))
    return PairMotion(float(moving.mean()), n, median_flow, model)


def work_gray(rgb: np.ndarray, size: int) -> np.ndarray:
    """Grey image shrunk so its long side is ``size`` (never enlarged)."""
    g = cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY)
    h, w = g.shape
    s = size / max(h, w)
    if s < 1:
        g = cv2.resize(g, (max(1, round(w * s)), max(1, round(h * s))), interpolation=cv2.INTER_AREA)
    return g


@dataclass
class MotionSignal:
    """Per-frame motion of a whole source. Index ``t`` describes frames ``t - step .. t``."""

    fps: float
    step: int  # frames between the compared frames
    moving: np.ndarray  # (T,) fraction of tracked points moving on their own; 0 for t < step
    n_points: np.ndarray  # (T,) tracked points per pair
    median_flow: np.ndarray  # (T,) px at the working resolution
    work_size: tuple[int, int] = (0, 0)  # (W, H) of the working images

    @property
    def n_frames(self) -> int:
        return len(self.moving)


class MotionMeter:
    """Streaming motion pass: ``push`` frames in order, then ``signal()``. Holds at most ``step`` grey
    images.

    Above ``pair_fps`` only every ``stride``-th frame's pair is measured (frames ``t - step .. t`` for
    ``t = step, step + stride, ...``): each pair is still ``step`` frames apart, so the thresholds keep
    their per-step meaning, and a frame not needed by any measured pair is not even converted to grey.
    A frame between two measured ones takes the smaller of their moving fractions: what both pairs
    around it say, so a flicker seen by one pair stays one sample wide for the running median to
    drop (the larger would widen it past the median), and an event shrinks by at most a frame at
    each end (its chunk still starts on a still frame: ``pad_s`` covers it).
    """

    def __init__(self, cfg: EventConfig, fps: float):
        self.cfg = cfg
        self.fps = fps
        self.step = step_frames(cfg, fps)
        self.stride = pair_stride(cfg, fps)
        self._recent: deque[tuple[int, np.ndarray]] = deque()  # (index, grey) still needed
        self._moving: list[float] = []
        self._n: list[int] = []
        self._flow: list[float] = []
        self._last = -1  # index of the last measured pair's frame
        self._size = (0, 0)

    def _needed(self, t: int) -> bool:
        """Frame ``t`` is one end of a measured pair."""
        return (t - self.step) % self.stride == 0 or t % self.stride == 0

    def push(self, rgb: np.ndarray) -> float:
        t = len(self._moving)
        self._moving.append(0.0)
        self._n.append(0)
        self._flow.append(0.0)
        if not self._needed(t):
            return 0.0
        g = work_gray(rgb, self.cfg.work_size)
        self._size = (g.shape[1], g.shape[0])
        while self._recent and self._recent[0][0] < t - self.step:
            self._recent.popleft()
        if t >= self.step and (t - self.step) % self.stride == 0:
            if self._recent and self._recent[0][0] == t - self.step and self._recent[0][1].shape == g.shape:
                m = pair_motion(self._recent[0][1], g, self.cfg)
                self._moving[t], self._n[t], self._flow[t] = m.moving_frac, m.n_points, m.median_flow
            self._fill(t)
        self._recent.append((t, g))
        return self._moving[t]

    def _fill(self, t: int) -> None:
        """Frames skipped since the last measured pair: the smaller moving fraction of the two pairs
        around them; points and flow of the earlier one."""
        lo = self._last
        if lo >= 0:
            m = min(self._moving[lo], self._moving[t])
            for i in range(lo + 1, t):
                self._moving[i], self._n[i], self._flow[i] = m, self._n[lo], self._flow[lo]
        self._last = t

    def signal(self) -> MotionSignal:
        lo = self._last  # frames after the last measured pair hold its values
        for i in range(lo + 1, len(self._moving)) if lo >= 0 else ():
            self._moving[i], self._n[i], self._flow[i] = self._moving[lo], self._n[lo], self._flow[lo]
        return MotionSignal(self.fps, self.step, np.array(self._moving, np.float64), np.array(self._n, np.int64),
                            np.array(self._flow, np.float64), self._size)


def motion_signal(frames: Iterable[Frame | np.ndarray], fps: float, cfg: EventConfig) -> MotionSignal:
    """The motion pass over a frame stream (``Frame`` objects or RGB arrays), in order."""
    meter = MotionMeter(cfg, fps)
    for f in frames:
        meter.push(f.rgb if isinstance(f, Frame) else f)
    return meter.signal()


def running_median(x: np.ndarray, width: int) -> np.ndarray:
    """Centred running median of odd ``width`` (edges use the available samples)."""
    if width <= 1 or len(x) == 0:
        return x.copy()
    r = width // 2
    xp = np.pad(x, r, mode="edge")
    win = np.lib.stride_tricks.sliding_window_view(xp, width)
    return np.median(win, axis=1)


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """Half-open [a, b) runs of True."""
    d = np.diff(np.r_[0, mask.astype(np.int8), 0])
    return list(zip(np.flatnonzero(d == 1).tolist(), np.flatnonzero(d == -1).tolist()))


@dataclass
class EventPlan:
    """What the event chunker found in one source."""

    signal: MotionSignal
    smoothed: np.ndarray  # (T,)
    events: list[tuple[int, int]]  # active frames [a, b) after merging and dropping, before padding
    spans: list[tuple[int, int]]  # chunk frame ranges [start, end)
    chunks: list[Chunk] = field(default_factory=list)

    def summary(self) -> dict[str, Any]:
        s = self.signal
        return {
            "method": "events",
            "n_frames": s.n_frames,
            "step_frames": s.step,
            "work_size": list(s.work_size),
            "events": [list(e) for e in self.events],
            "chunks": [list(c) for c in self.spans],
            "peak_moving_frac": round(float(self.smoothed.max()), 4) if s.n_frames else 0.0,
            "median_points": int(np.median(s.n_points[s.step:])) if s.n_frames > s.step else 0,
        }


def find_events(signal: MotionSignal, cfg: EventConfig, chunk_cfg: ChunkConfig | None = None
                ) -> tuple[np.ndarray, list[tuple[int, int]], list[tuple[int, int]]]:
    """Smoothed signal, active events [a, b) and chunk spans [start, end) (sorted by start)."""
    fps, T, k = signal.fps, signal.n_frames, signal.step
    if T == 0:
        return np.zeros(0), [], []
    med = _frames(cfg.smooth_s, fps, 1)
    sm = running_median(signal.moving, med + (med % 2 == 0))
    # Hysteresis: runs at or above `low` that reach `high` somewhere.
    events = [(a, b) for a, b in _runs(sm >= cfg.low) if sm[a:b].max() >= cfg.high]
    gap = _frames(cfg.merge_gap_s, fps)
    merged: list[tuple[int, int]] = []
    for a, b in events:
        if merged and a - merged[-1][1] < gap:
            merged[-1] = (merged[-1][0], b)
        else:
            merged.append((a, b))
    min_event = _frames(cfg.min_event_s, fps, 1)
    events = [(a, b) for a, b in merged if b - a >= min_event]
    # Chunk spans: from the last still frame before the motion, padded into the gaps (at most half way).
    pad = _frames(cfg.pad_s, fps)
    core = [(max(0, a - k), b) for a, b in events]
    spans = []
    for i, (s, e) in enumerate(core):
        lo = 0 if i == 0 else min(s, (core[i - 1][1] + s) // 2)
        hi = T if i == len(core) - 1 else max(e, (e + core[i + 1][0]) // 2)
        spans.append((max(lo, s - pad), min(hi, e + pad)))
    # Minimum length: widen around the centre, shifted to stay inside the video.
    min_len = min(T, max(_frames(cfg.min_chunk_s, fps), chunk_cfg.min_frames if chunk_cfg else 2, 2))
    widened = []
    for s, e in spans:
        if e - s < min_len:
            c = (s + e) / 2
            s = int(round(c - min_len / 2))
            s = min(max(0, s), T - min_len)
            e = s + min_len
        widened.append((s, e))
    # Maximum length: cut at the quietest moment that keeps every piece between half and all of
    # `max_len`, the pieces overlapping by `overlap` frames around each cut.
    max_len = max(_frames(cfg.max_chunk_s, fps), min_len, 2)
    overlap = min(_frames(cfg.split_overlap_s, fps), max_len // 2)
    out = []
    for s, e in widened:
        while e - s > max_len:
            lo = s + max_len // 2
            hi = min(s + max_len - (overlap + 1) // 2, e - max_len // 2)
            c = lo if hi <= lo else lo + int(np.argmin(sm[lo:hi + 1]))
            out.append((s, c + (overlap + 1) // 2))
            s = c - overlap // 2
        out.append((s, e))
    out.sort()
    return sm, events, out


def plan_events(signal: MotionSignal, cfg: EventConfig, chunk_cfg: ChunkConfig | None = None,
                video_instruction: str | None = None) -> EventPlan:
    sm, events, spans = find_events(signal, cfg, chunk_cfg)
    texts = [video_instruction] if video_instruction else []
    chunks = [Chunk(index=i, start=s, end=e, instructions=list(texts), origin="events")
              for i, (s, e) in enumerate(spans)]
    log.info("motion events %s -> chunks %s (peak moving fraction %.3f)", events, spans,
             float(sm.max()) if len(sm) else 0.0)
    return EventPlan(signal=signal, smoothed=sm, events=events, spans=spans, chunks=chunks)


def event_chunks(frames: Iterable[Frame], fps: float, cfg: EventConfig, chunk_cfg: ChunkConfig | None = None,
                 video_instruction: str | None = None) -> EventPlan:
    """The motion pass over ``frames`` (consumed), then the chunks. Holds no full-size frame."""
    return plan_events(motion_signal(frames, fps, cfg), cfg, chunk_cfg, video_instruction)
