"""The CPU default tracker: dense flow carries every point, reference alignment pins it down.

Per frame t and point (all steps batched over the points and over the query grids, :mod:`._tiles`;
the README's tracker section has figures):

0. **Hold.** A point whose evidence did not change since it was last measured (flow below
   ``still_flow_px``, its blurred patch as it was: a camera at rest) keeps its state (:mod:`._still`)
   and skips the steps below.
1. **Carry.** A point seen in frame t-1 moves by the DIS dense flow t-1 -> t at its position, and its
   affine map ``A`` (reference offsets -> current offsets) by the flow's local Jacobian. Dense flow
   propagates motion into texture-poor regions from their surroundings, so a point on a plain wall
   or under motion blur keeps a position instead of dying.
2. **Pin.** The point's reference patch, warped by ``A`` (so a turning or rolling surface still
   matches), is aligned to frame t (:mod:`._patch`). Where the point has texture of its own and the
   match is good, this position wins: it is measured against the reference, so static textured
   points do not drift and carried points are pulled back.
3. **Judge.** A point is invisible only with evidence: outside the image, or a textured point that
   matches its reference at neither scale, or a texture-poor point whose patch changed to something
   else (a new mean or new texture). Blur and flatness alone are not evidence. ``conf`` says how the
   position was held: the match score when pinned by its own texture, ``carried_conf`` when carried.
4. **Layers.** The pinned points of each query grid are split into motion layers
   (:mod:`._layers`): the static scene under the camera's motion, and each object that moves on its
   own, each with a RANSAC map reference -> t (a homography for the static scene, an affine map for
   an object). A point keeps the layer it was last explained by (a texture-poor one follows the
   layer its flow moves with, or the layer whose map shows its patch clearly better than its own
   layer's map: :mod:`._looks`). A static point off the homography's plane carries its own
   parallax (:mod:`._parallax`); a point of a plain wall, which has no texture to learn one from,
   takes the parallax of the plane fitted to the wall's edges (:mod:`._planes`).
5. **Re-find.** A point that did not pin at its flow prediction is placed by its own layer's
   map plus the residuals of its nearest pinned neighbours on that layer, interpolated with a
   robust weight (the grid is a mesh, :mod:`._mesh`; on an object's layer fitted as an affine
   function of where they lie). That is drift-free, and right where the flow is not
   (texture-poor regions under fast rotation; near an occluder, which drags the flow along; an object
   behind an occluder, whose layer goes on at constant velocity). Where the static layer's map is
   exact (a camera at rest), a static point is placed by that map alone unless its own patch shows
   that it moves with its neighbours (:mod:`._looks`). It is aligned there with a wider
   search, and a hidden textured point is also searched for exhaustively within ``refind_wide_px``
   (after a long occlusion the prediction can be far off), around its own layer's place and the
   place of the layer most of its pinned neighbours are on (it joins that layer if found there;
   :mod:`._refind`). A point that is not visible comes back as
   soon as it matches its reference (or, texture-poor, as soon as its patch looks like itself again),
   or when its centre window alone, or one half of its window, matches while its neighbours on the
   layer hold or the static layer's map is exact (an edge nearby still covers part of its window),
   where it was aligned or, where that alignment slid off, at its model's place.
   A grid whose static layer has had no map for :data:`LOST_AFTER` frames (nothing pinned, its
   reference frame's features not found: its scene left the view) is carried by the flow alone
   until it is re-anchored.
6. **Mesh.** Each point's affine map is refitted to its nearest pinned neighbours on its layer
   (reference -> frame t), so templates follow rotation and foreshortening without the drift of
   chained Jacobians.

Queries may be (N, 2) pixels in frame 0 or (N, 3) rows ``(t, u, v)``: a point starts at its own
frame and is tracked forwards (NaN and not visible before it). Per-frame grey images and flow live
in ``clip.cache`` (:mod:`._frames`), so several query grids of one clip share them. Large inputs are
tracked at a working resolution (long side ``work_size``); positions are in source pixels.
"""

from __future__ import annotations

import logging

import numpy as np

from ..config import Config
from ..registry import TRACKERS
from ..types import Clip, Tracks
from . import _layers, _looks, _mesh, _patch, _planes, _refind, _share, _still
from ._frames import FrameStore, to_source, to_work, work_scale
from ._state import State, layer_labels

log = logging.getLogger(__name__)
MAX_SEARCH = 256  # hidden points searched for per frame, at most
BACK_NEIGHBOURS = 0.35  # pinned fraction of its layer neighbours a point re-found by its centre needs
# A grid whose static layer has had no map this many frames in a row (nothing of it pinned, its
# reference frame's features not found: its scene has left the view, or is lost in blur) is
# carried by the flow and not searched for until a map comes back (FlowLKTracker._carry_lost).
LOST_AFTER = 5


def _lost(st: State) -> list[int]:
    """The grids (query frames) that are lost: no map of their static layer for LOST_AFTER frames."""
    return [r for r, n in st.unfitted.items() if n >= LOST_AFTER]


def split_queries(queries: np.ndarray, n_frames: int) -> tuple[np.ndarray, np.ndarray]:
    """(N, 2) at frame 0 or (N, 3) ``(t, u, v)`` -> (query frames (N,) int, pixels (N, 2))."""
    q = np.asarray(queries, dtype=np.float64)
    if q.ndim != 2 or q.shape[1] not in (2, 3):
        raise ValueError(f"queries must be (N, 2) or (N, 3), got {q.shape}")
    if q.shape[1] == 2:
        return np.zeros(len(q), np.int64), q
    t = q[:, 0].astype(np.int64)
    if len(t) and (t.min() < 0 or t.max() >= n_frames or np.any(t != q[:, 0])):
        raise ValueError("query frame indices must be integers within the clip")
    return t, q[:, 1:]


@TRACKERS.register("flowlk", auto_priority=90)
class FlowLKTracker:
    """The CPU default: dense flow carries every point, affine reference LK pins it, re-found after occlusion."""

    def __init__(self, cfg: Config):
        self.cfg = cfg.track

    def track(self, clip: Clip, queries: np.ndarray) -> Tracks:
        T = len(clip.frames)
        qt, quv = split_queries(queries, T)
        # The queries are tracked in one order whatever order they come in (query frame, row,
        # column: a grid's own order), so a point's track does not depend on it: the order decides
        # which of two equally near neighbours the mesh takes (before the alignment's tiles held
        # their own context it also decided which tiles shared a mosaic; over random orders fr1_rpy's
        # delta_avg was then 0.689-0.701, 0.720 in grid order).
        order = np.lexsort((quv[:, 0], quv[:, 1], qt))
        if np.any(order != np.arange(len(order))):
            tr = self._track(clip, qt[order], quv[order])
            back = np.argsort(order)
            return Tracks(uv=tr.uv[:, back], vis=tr.vis[:, back], tracker=tr.tracker, conf=tr.conf[:, back])
        return self._track(clip, qt, quv)

    def _track(self, clip: Clip, qt: np.ndarray, quv: np.ndarray) -> Tracks:
        c = self.cfg
        T = len(clip.frames)
        W, H = clip.size
        s = work_scale((W, H), c.work_size)
        fs = FrameStore.of(clip, s, c.flow_scale, c.flow_preset)
        N = len(quv)
        q = to_work(quv, s).astype(np.float32)
        self._lo, self._hi = to_work(np.zeros(2), s), to_work(np.array([W - 1.0, H - 1.0]), s)
        st = State(T, N)
        st.layers = {int(r): _layers.Layers(N, outlier_px=c.model_outlier_px) for r in np.unique(qt)}
        st.sort_neighbours(q, qt)
        self._share = sh = _share.Shared(N, c.share_px)
        still = _still.Still(N, c.half_window, c.still_grey, c.still_flow_px)
        for t in range(T):
            act = np.flatnonzero((qt < t) & ~sh.on)
            if len(act):
                kept = self._hold(fs, t, act, qt, q, st, still)
                run = act[~np.isin(act, kept)]
                self._step(fs, t, run, qt, q, st, kept)
                _mesh.mesh_affine(self.cfg, st, t, run, qt, q)
                held = act[st.pinned(t, c.pinned_conf)[act]]
                st.A_pin[held] = st.A[held]
                still.keep(fs.blurred(t), run, st.P[t, run])
                sh.fill(st, t, qt)
            new = np.flatnonzero(qt == t)
            if len(new) and t > 0:
                sh.begin(st, t, new, q, qt, *self._sources(st, t, qt, q))
            st.P[t, new], st.vis[t, new], st.conf[t, new] = q[new], True, 1.0
            st.last_seen[new] = t
        uv = to_source(st.P, s)
        inside = self._inside(st.P)
        uv[~inside] = np.nan
        vis = st.vis & inside
        log.debug("flowlk: %d points, %d frames: %.0f%% of active pairs visible, %.0f%% pinned", N, T,
                  100 * vis[qt[None] <= np.arange(T)[:, None]].mean(), 100 * (st.conf >= c.pinned_conf).mean())
        for k in range(N):  # the query rows are the queries, exactly
            uv[qt[k], k] = quv[k]
        return Tracks(uv=uv.astype(np.float32), vis=vis, tracker="flowlk", conf=np.where(vis, st.conf, 0.0))

    def _hold(self, fs: FrameStore, t: int, act: np.ndarray, qt: np.ndarray, q: np.ndarray, st: State,
              still: _still.Still) -> np.ndarray:
        """The points of ``act`` held in frame t where they were (:mod:`._still`), their state
        (place, visibility, confidence; the map is kept) carried over from frame t - 1."""
        c = self.cfg
        cand = act[still.has[act]] if t > 0 and c.still_grey > 0 else act[:0]
        # A point outside the frame is not held: its patch there is the border's, and its place a
        # prediction that must follow its layer until it comes back into view.
        cand = cand[self._inside(st.P[t - 1, cand])]
        if not len(cand):
            return cand
        # A point not pinned by its own texture (carried, or hidden) has a place that is its layer's
        # prediction, and a plain patch or a resting occluder says nothing of where that layer
        # goes: it is held only on the static layer of a grid whose static map is exact (a camera
        # at rest). Holding every hidden point cost the synthetic hard scene's re-finds
        # 0.90 -> 0.898 (a box carried behind a still occluder stopped with it).
        pinned = st.pinned(t - 1, c.pinned_conf)
        if not pinned[cand].all():
            labels = layer_labels(st)
            exact = _looks.exact_grids(st, t - 1, q, labels, pinned)
            still_layer = np.isin(qt[cand], list(exact)) & (labels[cand] == 0) & ~st.moving[cand]
            cand = cand[pinned[cand] | still_layer]
        p = st.P[t - 1, cand]
        k = cand[still.held(fs.blurred(t), cand, p, fs.sample_flow(t - 1, t, p))]
        st.P[t, k], st.vis[t, k], st.conf[t, k] = st.P[t - 1, k], st.vis[t - 1, k], st.conf[t - 1, k]
        st.last_seen[k[st.vis[t, k]]] = t
        return k

    def _step(self, fs: FrameStore, t: int, act: np.ndarray, qt, q, st: State, kept: np.ndarray) -> None:
        """Frame t of points ``act``; points ``kept`` were held where they were (:meth:`_hold`) and
        count, where pinned, in their grids' layer fits."""
        c = self.cfg
        prev = st.P[t - 1, act]
        known = np.all(np.isfinite(prev), 1)
        f_pred = prev.copy()
        f_pred[known] = prev[known] + fs.sample_flow(t - 1, t, prev[known])
        A_f = st.A[act].copy()
        if known.any():
            A_f[known] = self._flow_jacobian(fs, t, prev[known]) @ A_f[known]
        # A hidden point of a lost grid is not aligned at its flow prediction (a guess in a view
        # its scene has left): its match says it is not in view. Its grid is still fitted and
        # re-anchored below, and once re-anchored the point is placed and searched for at once.
        gone = np.isin(qt[act], _lost(st)) & ~st.vis[t - 1, act]
        m1 = self._align(fs, t, act, qt, q, A_f, f_pred, c.search_px, 0, skip=gone)
        pin1 = self._pinned(m1) & known
        st.P[t, act[pin1]], st.A[act[pin1]] = m1.pos[pin1], A_f[pin1]
        st.vis[t, act[pin1]], st.conf[t, act[pin1]] = True, np.clip(m1.score[pin1], 0, 1)
        self._share.fill(st, t, qt, maps=False)  # derived points whose source pinned count in their layers' fits
        pinned = st.pinned(t, c.pinned_conf)
        # The points each grid's layers are fitted to (sorted): pinned, held, or derived from a pinned one.
        fits = np.union1d(np.flatnonzero(self._share.on & (qt < t) & pinned),
                          np.concatenate([act[pin1], kept[pinned[kept]]]))
        for r in np.unique(qt[np.concatenate([act, kept])]):
            on = fits[qt[fits] == r]
            lay = st.layers[r]
            lay.fit(t, q, st.P[t], on)
            _planes.follow(lay, fs, int(r), t, q, qt == r)
            if lay.born is not None:  # its points that stopped pinning before it was born join it
                lay.adopt(lay.born, qt == r, q, st.P, st.vis & (st.conf >= c.pinned_conf), t,
                          c.refind_wide_frames, st.cand[:, :8], float(np.median(st.cand_d[qt == r, 0])))
            if 0 not in lay.now and c.anchor_inliers > 0 and t >= st.anchor_next.get(int(r), 0):
                self._anchor(fs, int(r), t, lay, st)
            st.unfitted[int(r)] = 0 if 0 in lay.now else st.unfitted.get(int(r), 0) + 1
        rest = np.flatnonzero(~pin1)
        lost = np.isin(qt[act[rest]], _lost(st))
        if lost.any():
            self._carry_lost(st, t, act[rest[lost]], m1, rest[lost], f_pred[rest[lost]], A_f[rest[lost]])
            rest = rest[~lost]
        if not len(rest):
            return
        k = act[rest]
        seen_before = (st.vis[t - 1, k] & np.all(np.isfinite(f_pred[rest]), 1)
                       & (m1.texture[rest] < c.min_texture))  # textured points are labelled by their pins
        for r in np.unique(qt[k]):
            on = np.flatnonzero(seen_before & (qt[k] == r))
            st.layers[r].follow_flow(k[on], q, f_pred[rest[on]], t)
            _looks.follow_looks(fs, t, int(r), k[on], q, st, c.half_window)
        # Each point's layer homography plus interpolated residuals of the pinned points: drift-free.
        # Measured and dropped: a local affine model of the nearest pinned points as a second
        # hypothesis (verified by its match score) let false matches pin on fr1_rpy (delta_avg 0.64
        # against 0.70), and the flow alone for carried points drifts (0.61).
        labels = layer_labels(st)  # final for this frame: the model and the re-find share them
        m_pred, A_m, fitted = _mesh.motion_model(c, k, st, t, qt, q, labels)
        m2 = self._align(fs, t, k, qt, q, A_m, m_pred, c.refind_px, 1)
        has_m = np.all(np.isfinite(m_pred), 1)
        pin2 = self._pinned(m2) & has_m
        was = st.vis[t - 1, k]
        fp = f_pred[rest]
        # Too few pinned points for a model, or a layer carried on at constant velocity or fitted to
        # few points, while the point was in view a frame ago: the flow follows it better (fr1_rpy's
        # fastest chunk: delta_avg 0.75 against 0.66 with the model).
        use_flow = (~has_m | ((fitted < 2) & was)) & np.all(np.isfinite(fp), 1)
        pos = np.where(pin2[:, None], m2.pos, np.where(use_flow[:, None], fp, m_pred))
        A_new = np.where(use_flow[:, None, None], A_f[rest], A_m)
        exact = _looks.exact_grids(st, t, q, labels, st.pinned(t, c.pinned_conf))
        _looks.hold_still(fs, t, k, qt, q, st, labels, pos, ~pin2 & ~use_flow, A_m, exact, c.half_window)
        m = _patch.pick(m1, rest, m2, ~use_flow)
        # Only hidden points are searched for: one that was in view a frame ago and did not pin is
        # carried (searching for those too cost 60% of the time on fr1_rpy and made false re-finds).
        # Only points hidden for a short while are searched for, at most MAX_SEARCH a frame (the most
        # recently hidden first): many query grids of a long chunk hold thousands of hidden points.
        hidden_for = t - st.last_seen[k]
        wide = np.flatnonzero(~pin2 & ~was & (m.texture >= c.min_texture) & self._inside(pos)
                              & (hidden_for <= c.refind_wide_frames))
        wide = wide[np.argsort(hidden_for[wide], kind="stable")[:MAX_SEARCH]]
        if len(wide) and c.refind_wide_px > 0:
            other, p_other, A_other = _mesh.other_layer(c, k[wide], st, t, qt, q, labels)
            m3, A3, by_other = _refind.search(c, self._align, fs, t, k[wide], qt, q, pos[wide], A_new[wide],
                                              st.A_pin[k[wide]], p_other, A_other)
            pin3 = self._pinned(m3)
            w3 = wide[pin3]
            for r in np.unique(qt[k[w3]]):  # found where the other layer puts it: it moves with that one
                sel = pin3 & by_other & (qt[k[wide]] == r)
                st.layers[r].label[k[wide[sel]]] = other[sel]
            pin2[w3], pos[w3], A_new[w3] = True, m3.pos[pin3], A3[pin3]
            m = _patch.merge(m, w3, m3, pin3)
        textured = m.texture >= c.min_texture
        evidence = self._evidence(m)
        # A hidden textured point whose centre window, or one half of its window, matches though its
        # whole window does not (a nearby edge covers part of it) is back, carried, where its layer was
        # fitted in this frame and enough of its neighbours on the layer are pinned. Without that last
        # condition a few false re-finds under fr1_rpy's fast turns pinned later and dragged their
        # layer (at chunk end 0.62 -> 0.47 on its fastest chunk); with it fr1_rpy is unchanged. On the
        # synthetic scene the centre window took visibility agreement 0.944 -> 0.948 and re-found
        # 0.65 -> 0.67; the half windows (at ncc_side_back 0.95; at 0.9 a third of the points they
        # brought back were 5-15 px off) 0.949 -> 0.951 and 0.683 -> 0.688, each of the 44 pairs they
        # made visible within 2 px. Outside the frame nothing is back (scores far outside it are junk:
        # _patch.align).
        back = ~pin2 & ~was & textured & (fitted > 0) & np.all(np.isfinite(m_pred), 1) & self._inside(m.pos)
        side = np.flatnonzero(back & (m.score_centre < c.ncc_centre_back))
        back[side] = _refind.side_score(c, fs, t, k[side], qt, q, A_new[side], m.pos[side]) >= c.ncc_side_back
        # Where the static layer's map is exact (a camera at rest), a static point's own match at its
        # place is enough: the synthetic scene's re-found 0.694 -> 0.704, visibility agreement 0.952
        # -> 0.956; fr1_rpy, whose hand-held frames are seldom exact: its windows' at end 0.835 -> 0.836.
        back[back] = self._may_come_back(st, t, k[back], qt, labels, exact)
        pos = np.where((back & m.ok)[:, None], m.pos, pos)
        inside = self._inside(pos)
        # The same tests at the model's place, where the alignment slid off it: the rest of the
        # window, still covered or outside the frame, pulls LK away from a right place (on the
        # synthetic scene the model's place within 0.1 px of the truth, the aligned one 7-8 px off;
        # re-found 0.890 -> 0.901, visibility agreement 0.956 -> 0.958; fr1_rpy: one chunk's AJ
        # 0.629 -> 0.631, the rest equal). Thresholds lower than ncc_centre_back and ncc_side_back
        # there brought back points still covered. Points hidden for longer than
        # refind_wide_frames count too (scoring one place is cheap).
        rows = np.flatnonzero(~pin2 & ~was & textured & ~back & (fitted > 0) & has_m & inside)
        rows = rows[np.argsort(hidden_for[rows], kind="stable")[:MAX_SEARCH]]
        rows = rows[self._may_come_back(st, t, k[rows], qt, labels, exact)]
        back[rows] = _refind.at_place(c, self._align, fs, t, k[rows], qt, q, A_new[rows], pos[rows])
        # A hidden texture-poor point comes back unpinned only where its layer was fitted in this
        # frame: a layer carried on at constant velocity is a guess, not evidence of where it is.
        seen = inside & (pin2 | back | np.where(was, ~evidence, ~textured & ~evidence & (fitted > 0)))
        st.P[t, k], st.A[k] = pos, A_new
        st.vis[t, k] = seen
        st.last_seen[k[seen]] = t
        st.conf[t, k] = np.where(pin2, np.clip(m2.score, 0, 1), c.carried_conf) * seen

    def _sources(self, st: State, t: int, qt: np.ndarray, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Every point's layer label and whether it is held in frame t by its own texture or by its
        grid's exact static map (:func:`._looks.exact_grids`): what a derived point's source needs
        (:mod:`._share`)."""
        labels = layer_labels(st)
        pinned = st.pinned(t, self.cfg.pinned_conf)
        exact = _looks.exact_grids(st, t, q, labels, pinned)
        return labels, pinned | (np.isin(qt, list(exact)) & st.vis[t])

    def _may_come_back(self, st: State, t: int, idx: np.ndarray, qt: np.ndarray, labels: np.ndarray,
                       exact: set[int]) -> np.ndarray:
        """(len(idx),) whether hidden points ``idx`` may come back by a partial match (their centre
        or half window) in frame t: static points of a grid whose static map is exact there
        (:func:`._looks.exact_grids`), or points enough of whose neighbours on their layer are pinned."""
        sure = np.isin(qt[idx], list(exact)) & (labels[idx] == 0)
        return sure | (_refind.surroundings_held(self.cfg, st, t, idx, labels) >= BACK_NEIGHBOURS)

    def _carry_lost(self, st: State, t: int, k: np.ndarray, m1: _patch.Match, rows: np.ndarray, fp: np.ndarray,
                    A_f: np.ndarray) -> None:
        """Points ``k`` of grids that are lost (:data:`LOST_AFTER`), which did not pin at their flow
        prediction: carried by the flow, judged by the flow's match ``m1`` (its rows ``rows``) as a
        point in view is, and neither placed by their layer (it has no map) nor searched for. The
        layer's extrapolated map and the wide search were most of the time of a grid that left the
        view, and bought nothing: on fr1_rpy's first 48 frames (the grid out of view from frame 27)
        24 -> 16 ms a frame, with 11 query grids of that chunk 5.8 -> 4.8 s; over fr1_rpy's 17
        windows tracked 0.920 -> 0.921, at end 0.839, delta_avg 0.681 -> 0.686. After 3 frames
        instead of 5: 15.5 ms, but at end 0.832; after 8: delta_avg 0.684. Hiding their
        texture-poor points as well (no map, so no evidence where they are) raised AJ 0.50 -> 0.52
        but cut at end to 0.67: blur and flatness alone are not evidence. Not aligning their hidden
        points at all (``_step``) took that clip 16 -> 13 ms a frame, the windows' at end 0.839 ->
        0.835 (tracked 0.920, delta_avg 0.686 kept)."""
        c = self.cfg
        m = _patch.take(m1, rows)
        pos = np.where(np.all(np.isfinite(fp), 1)[:, None], fp, st.P[t - 1, k])
        seen = self._inside(pos) & st.vis[t - 1, k] & ~self._evidence(m)
        st.P[t, k], st.A[k] = pos, A_f
        st.vis[t, k] = seen
        st.last_seen[k[seen]] = t
        st.conf[t, k] = c.carried_conf * seen

    def _anchor(self, fs: FrameStore, r: int, t: int, lay: _layers.Layers, st: State) -> None:
        """Give grid r's static layer, which pinned too few points to be fitted in frame t (fast
        motion, blur), a map measured another way: ORB features of its reference frame matched to
        frame t. Without it the layer is carried at constant velocity, drifts, and the grid seldom
        finds its way back: over 17 overlapping 48-frame windows of fr1_rpy, tracked 0.87 -> 0.92,
        at end 0.63 -> 0.84, delta_avg 0.642 -> 0.681; two windows that started before its fastest
        turns went from 0.30 and 0.26 to 0.55 and 0.46. Only a layer not fitted at all is anchored:
        replacing one fitted to a few pinned points as well (those fits are better than a
        homography of the whole frame's features) gave 0.677. After three failures in a row it is
        tried every second frame, after six every fourth: a grid that left the view (the bench
        clip's) costs a tenth less time (24.3 -> 22.4 ms a frame), and the windows 0.685 -> 0.681;
        doubling the wait after each failure (up to 8 frames) cost the windows that recover later
        (0.677)."""
        H = _layers.feature_homography(*fs.features(r), *fs.features(t), self.cfg.model_outlier_px,
                                       self.cfg.anchor_inliers)
        if H is not None:
            lay.anchor(0, t, H)
            st.anchor_fails[r] = 0
            return
        n = st.anchor_fails[r] = st.anchor_fails.get(r, 0) + 1
        st.anchor_next[r] = t + (1 if n < 3 else 2 if n < 6 else 4)

    def _evidence(self, m: _patch.Match) -> np.ndarray:
        """(N,) evidence that a point is not in view: a textured point matches its reference at
        neither scale, a texture-poor one's patch changed to something else (a new mean or new
        texture). Blur and flatness alone are not evidence."""
        c = self.cfg
        return np.where(m.texture >= c.min_texture, (m.score < c.ncc_occluded) & (m.score_blur < c.ncc_occluded),
                        (m.mean_change > c.flat_mean_change) | (m.sd_rise > c.flat_sd_rise))

    def _pinned(self, m: _patch.Match) -> np.ndarray:
        c = self.cfg
        return m.ok & (m.texture >= c.min_texture) & (m.score >= c.ncc_pin) & self._inside(m.pos)

    def _align(self, fs, t, idx, qt, q, A, pred, search, levels, skip=None) -> _patch.Match:
        """Align points ``idx`` at ``pred`` in frame t, all reference frames at once (:mod:`._tiles`);
        points ``skip`` ((len(idx),) bool) are not aligned: their match is one of a point out of
        view (no texture, not pinned, its patch changed)."""
        if skip is not None and skip.any():
            run = np.flatnonzero(~skip)
            part = self._align(fs, t, idx[run], qt, q, A[run], pred[run], search, levels)
            return _patch.merge(_patch.out_of_view(pred), run, part, np.arange(len(run)))
        c = self.cfg
        ok = np.all(np.isfinite(pred), 1)
        safe = np.where(ok[:, None], pred, q[idx])  # a point with no prediction is scored but never pinned
        m = _patch.align_refs(fs.refs(qt[idx]), q[idx], A, fs.grey(t), fs.blurred(t), safe, c.half_window, search,
                              levels, min_texture=c.min_texture, blur_below=c.ncc_occluded)
        m.ok &= ok
        return m

    def _inside(self, p: np.ndarray) -> np.ndarray:
        lo, hi = self._lo, self._hi
        with np.errstate(invalid="ignore"):
            return np.all((p >= lo) & (p <= hi), axis=-1)

    def _flow_jacobian(self, fs: FrameStore, t: int, p: np.ndarray) -> np.ndarray:
        """(n, 2, 2) local Jacobian of the map x -> x + flow(x) by central differences over
        ``jacobian_px``, clamped to a sane range so one bad flow sample cannot fold a template."""
        h = float(self.cfg.jacobian_px)
        d = np.array([[h, 0], [-h, 0], [0, h], [0, -h]], np.float32)
        f = fs.sample_flow(t - 1, t, (p[:, None, :] + d[None]).reshape(-1, 2)).reshape(len(p), 4, 2)
        J = np.empty((len(p), 2, 2), np.float32)
        J[:, :, 0] = (f[:, 0] - f[:, 1]) / (2 * h)
        J[:, :, 1] = (f[:, 2] - f[:, 3]) / (2 * h)
        return np.eye(2, dtype=np.float32)[None] + np.clip(J, -0.3, 0.3)

