"""The CPU default tracker on real footage.

TUM fr1_rpy (static desk, fast hand-held rotation) against ground-truth 2D tracks from its depth and
motion capture (:mod:`tum_tracks`), scored as TAP-Vid does (:mod:`tapvid`) per 48-frame chunk; and
the static-camera clips, where a background point's patch that nothing covers must stay put."""

from __future__ import annotations

import functools
import logging

import cv2
import numpy as np
import pytest

from traceforge import geometry as geo
from traceforge.config import Config
from traceforge.io import open_source
from traceforge.types import Chunk, Clip

from scenetools import tracked
from tapvid import tapvid_metrics
from tum_tracks import TumGroundTruth

pytestmark = pytest.mark.real
log = logging.getLogger(__name__)
WINDOW = 48


def chunks(frames: np.ndarray, step: int = WINDOW):
    """(start, end, clip) of each window of ``WINDOW`` frames, one starting every ``step`` frames."""
    for a in range(0, len(frames), step):
        b = min(a + WINDOW, len(frames))
        if b - a >= (Config().chunk.min_frames if step == WINDOW else WINDOW):
            yield a, b, Clip(chunk=Chunk(0, a, b), frames=frames[a:b], depth=None, indices=np.arange(a, b),
                             fps=30.0)


def end_frame(vis: np.ndarray) -> int:
    """The chunk's last frame with at least 10% of the grid in view: under the fast rotation every
    point of some chunks leaves the view before the chunk ends."""
    return int(np.flatnonzero(vis.sum(1) >= 0.1 * vis.shape[1]).max())


@functools.lru_cache(maxsize=1)
def fr1_rpy(folder) -> tuple[np.ndarray, TumGroundTruth]:
    """The clip's frames and its ground truth, read once for every test here: the ground truth's
    per-frame z-buffers cost most of these tests' time (a second of it per 3 frames) and are the
    same for every tracker and window."""
    src = open_source(folder)  # as the pipeline reads it: the sidecar's distortion removed
    frames = np.stack([f.rgb for f in src.frames()])
    gt = TumGroundTruth(folder, src.info.K, np.asarray(src.info.extra["dist_removed"]))
    src.close()
    frames.flags.writeable = False
    return frames, gt


@pytest.fixture(scope="module", autouse=True)
def _drop_fr1_rpy():
    """The cached clip and z-buffers (600 MB) go with this module, not with the test session."""
    yield
    fr1_rpy.cache_clear()


def score_fr1_rpy(folder, name: str, step: int = WINDOW) -> list[dict]:
    frames, gt = fr1_rpy(folder)
    q = geo.grid_points(frames.shape[2], frames.shape[1], 20)
    rows = []
    for a, b, clip in chunks(frames, step):
        tr = tracked(name, clip, q)
        g = gt.tracks(a, b, q)
        m = tapvid_metrics(tr.uv, tr.vis, g["uv"], g["vis"], frames.shape[2], g["known"])
        gv = g["vis"] & g["known"]
        e = end_frame(gv)
        m.update(start=a, end=b, end_frame=a + e, at_end=float(tr.vis[e][gv[e]].mean()),
                 in_view=int(gv[1:].sum()), tracked_pairs=int((tr.vis & gv)[1:].sum()),
                 end_pairs=int(gv[e].sum()), end_tracked=int((tr.vis[e] & gv[e]).sum()))
        rows.append(m)
        log.info("fr1_rpy %s [%d, %d): tracked %.2f, at end (frame %d) %.2f, delta_avg %.3f, AJ %.3f, "
                 "OA %.3f, median %.1f px", name, a, b, m["tracked"], a + e, m["at_end"], m["delta_avg"],
                 m["aj"], m["oa"], m["median_px"])
    return rows


def test_fr1_rpy_against_mocap_ground_truth(shared_data):
    folder = shared_data / "real" / "tum_fr1_rpy"
    rows = score_fr1_rpy(folder, "flowlk")
    assert len(rows) == 4
    tracked = sum(r["tracked_pairs"] for r in rows) / sum(r["in_view"] for r in rows)
    at_end = sum(r["end_tracked"] for r in rows) / sum(r["end_pairs"] for r in rows)
    delta = float(np.mean([r["delta_avg"] for r in rows]))
    # Measured: tracked 0.87-0.98 per chunk (0.954 over all), at end 0.66-1.00 (0.917), delta_avg
    # 0.686-0.741 (0.718 mean), AJ 0.52-0.63, OA 0.91-0.96; 0.712 before a lost grid was carried by
    # the flow alone (FlowLKTracker._carry_lost). The alignment's tiles hold their own
    # context (no point's track depends on which points share a mosaic) and a grid whose static
    # layer pins nothing is re-anchored by features. Before both (commit 47cad1e): 0.967, 0.936,
    # 0.720, a figure that hung on the tile layout: three random query orders gave 0.689-0.701,
    # and over the 17 windows of the next test it was 0.631 against 0.686 now.
    # Before (one homography): 0.83-0.99 (0.955), 0.55-1.00 (0.93), 0.674-0.741 (0.706), AJ
    # 0.49-0.63, OA 0.93-0.96. lk: 0.10-0.33, 0.00-0.02, 0.07-0.26.
    # Must hold 0.85 / 0.75 / 0.70; goal 0.95 / 0.90 / 0.80 (the ground truth's ceiling is ~0.83).
    # Points pinned by their own texture score delta_avg 0.776 on these chunks (0.739 over the 17
    # windows of the next test; carried ones 0.723 and 0.698): their error against the mocap is
    # mostly a shift common to the frame (median 2.3 px 1-3 frames after the reference, 9.9 px
    # 24-47 frames after it), which a mocap-to-colour time offset does not explain (+-10 ms made
    # it worse). So 0.80 is above what this ground truth credits even the pinned points with.
    # Not met per chunk: [0, 48) and the fastest chunk [48, 96) end at 0.67 and 0.66 (on their
    # last frames with a tenth of the grid in view), [0, 48) has delta_avg 0.686.
    assert tracked >= 0.85 and at_end >= 0.75 and delta >= 0.70, rows
    assert all(r["tracked"] >= 0.85 and r["delta_avg"] >= 0.67 and r["oa"] >= 0.87 for r in rows), rows
    lk = score_fr1_rpy(folder, "lk")
    assert all(r["delta_avg"] >= l["delta_avg"] + 0.3 for r, l in zip(rows, lk))


def test_fr1_rpy_wherever_the_grid_starts(shared_data):
    """The chunks above start at fixed frames. A grid that starts anywhere must hold as well: 17
    windows of 48 frames, one starting every 8 frames, each a fresh grid. Windows that start just
    before the fastest turns are where a grid loses its lock (nothing pins under the blur, the
    static layer drifts at constant velocity) and must find its way back (the static layer's map
    from ORB features of the reference frame, :meth:`FlowLKTracker._anchor`)."""
    rows = score_fr1_rpy(shared_data / "real" / "tum_fr1_rpy", "flowlk", step=8)
    assert len(rows) == 17
    mean = {k: float(np.mean([r[k] for r in rows])) for k in ("tracked", "at_end", "delta_avg", "aj", "oa")}
    log.info("fr1_rpy over %d windows: %s, lowest delta_avg %.3f", len(rows), mean, min(r["delta_avg"] for r in rows))
    # Measured: tracked 0.92, at end 0.84, delta_avg 0.686 (lowest 0.47), AJ 0.50, OA 0.91 (0.681
    # before a lost grid was carried by the flow alone, FlowLKTracker._carry_lost). Without
    # the re-anchoring 0.87, 0.63, 0.642 (lowest 0.26: the grid never came back), AJ 0.47, OA 0.89;
    # before the alignment's tiles held their own context (commit 47cad1e) 0.86, 0.57, 0.631
    # (lowest 0.21), AJ 0.47, OA 0.88. Windows through the fastest turns stay near 0.5 and 0.6:
    # there the mocap projection itself is several pixels off (a rolling shutter under 8 degrees a
    # frame), and points the grid pinned sit 8-10 px from it.
    assert mean["tracked"] >= 0.90 and mean["at_end"] >= 0.78 and mean["delta_avg"] >= 0.67, rows
    assert min(r["delta_avg"] for r in rows) >= 0.40, rows


def test_a_grid_lost_to_a_cut_comes_back_with_its_scene(shared_data):
    """A cut to another scene and back: fr1_rpy's frames 0-15, 12 frames of 7-Scenes' redkitchen,
    then frames 0-15 again. While the other scene shows, the grid is lost (nothing of it pins, its
    reference frame's features are not found) and is carried by the flow alone: no false re-finds
    in a scene it is not in (before, up to 7 points a frame pinned there). When its scene returns
    it is re-anchored within a few frames, where it was the first time. Measured: at most 1 point
    pinned a frame in the other scene; on the third frame after the return, 329 points visible
    again (332 on that frame the first time), median 2.6 px from the first pass, 0.2 px three
    frames later."""
    def frames(name: str, n: int) -> np.ndarray:
        src = open_source(shared_data / "real" / name)
        out = np.stack([f.rgb for _, f in zip(range(n), src.frames())])
        src.close()
        return out

    scene, other = frames("tum_fr1_rpy", 16), frames("redkitchen_tum", 12)
    fr = np.concatenate([scene, other, scene])
    T, H, W = fr.shape[:3]
    q = geo.grid_points(W, H, 20)
    tr = tracked("flowlk", Clip(chunk=Chunk(0, 0, T), frames=fr, depth=None, indices=np.arange(T), fps=30.0), q)
    pinned = (tr.vis & (tr.conf >= 0.5)).sum(1)
    assert pinned[16:28].max() <= 2, pinned[16:28]
    back = 28 + 3  # the same frame as frame 3
    first, again = tr.vis[3], tr.vis[back]
    assert again[first].mean() >= 0.85, (first.sum(), (first & again).sum())
    d = np.linalg.norm(tr.uv[back] - tr.uv[3], axis=1)[first & again]
    assert np.median(d) <= 4.0 and np.median(np.linalg.norm(tr.uv[back + 3] - tr.uv[6], axis=1)[tr.vis[back + 3] & tr.vis[6]]) <= 1.0


@pytest.mark.parametrize("name", ["03_blocks.mp4", "pstudio.mp4"])
def test_static_camera_background_stays_put(shared_data, name):
    """A static camera: where a grid point's 15x15 patch matches the reference frame's (mean grey
    difference under 6: nothing covers it), the point must be visible and within 1 px of its start."""
    src = open_source(shared_data / "real" / name)
    frames = np.stack([f.rgb for f in src.frames()])
    src.close()
    T, H, W = frames.shape[:3]
    q = geo.grid_points(W, H, 20)
    r = 7
    ui = np.clip(np.rint(q[:, 0]).astype(int), r, W - r - 1)
    vi = np.clip(np.rint(q[:, 1]).astype(int), r, H - r - 1)
    # Away from what moves (the "away from the hands"): the point and every grid point
    # within 2.5 grid steps of it are uncovered throughout the chunk.
    dist = np.linalg.norm(q[:, None] - q[None], axis=-1)
    around = dist <= 2.5 * np.sort(dist, 1)[:, 1].max() + 1e-6
    vis_unc, near_unc, near_away = [], [], []
    for a, b, clip in chunks(frames):
        tr = tracked("flowlk", clip, q)
        g = np.stack([cv2.cvtColor(f, cv2.COLOR_RGB2GRAY).astype(np.float32) for f in clip.frames])
        patches = np.stack([g[:, v - r: v + r + 1, u - r: u + r + 1] for u, v in zip(ui, vi)], 1)
        uncovered = np.abs(patches - patches[:1]).mean((2, 3)) < 6.0
        moved = np.linalg.norm(np.nan_to_num(tr.uv, nan=1e6) - q[None], axis=-1)
        away = uncovered & ~(around & ~uncovered.all(0)[None]).any(1)[None]
        vis_unc.append(tr.vis[uncovered].mean())
        near_unc.append((moved[uncovered] <= 1.0).mean())
        near_away.append((moved[away] <= 1.0).mean())
        log.info("%s [%d, %d): uncovered pairs %.2f, visible there %.3f, within 1 px %.3f (away from "
                 "what moves: %d pairs, %.4f)", name, a, b, uncovered.mean(), vis_unc[-1], near_unc[-1],
                 away.sum(), near_away[-1])
    # Measured: visible 0.995-1.000 per chunk; within 1 px 0.956-0.993 (03_blocks), 0.972-0.991
    # (pstudio); away from what moves 0.997-1.000 and 0.995-1.000 (0.957-0.991 and 0.985-1.000
    # before a static point's "moving" verdict cleared where the map's place shows its reference,
    # tracking._looks.STILL_GREY). Before a camera at rest got the identity for its static map
    # (tracking._layers._at_rest) pstudio's were 0.920-0.989, away 0.947-1.000 (its homography,
    # fitted to noise, bent a pixel off near the frame's edges); before static points were held by
    # the static layer's exact map (tracking._looks) 0.756-0.983: the plain floor and walls beside
    # the moving people were dragged by the people's pinned points, which are on the static layer
    # until they get one of their own.
    assert min(vis_unc) >= 0.98
    assert min(near_unc) >= 0.95 and np.mean(near_unc) >= 0.97
    assert min(near_away) >= 0.99, near_away
