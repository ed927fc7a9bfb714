"""RGB-only depth and camera motion: keyframe structure from motion with pycolmap's bundle adjustment.

Per chunk: corner tracks (LK) -> keyframes by parallax -> two-view init -> incremental PnP and
triangulation -> pycolmap bundle adjustment (focal refined unless K is given) -> PnP for the frames in
between (:mod:`._sfm`); plane-sweep stereo for the reference frame's dense depth (:mod:`._stereo`);
depth at every tracked grid point from its own multi-frame triangulation, or for points that move
against the camera model, from a rigid per-frame PnP fit of the moving cluster. Monocular scale is
unknown: depths are "relative", normalised so that the median reference-frame depth of the static
points is 1. See docs/colmap.md.
"""

from __future__ import annotations

import logging

import cv2
import numpy as np

from .. import geometry as geo
from ..backend_config import ColmapConfig
from ..config import Config
from ..registry import CAMERAS
from ..types import Cameras, Clip, SourceInfo, Tracks
from ._checks import REST_PX, at_rest, check_query_depth, check_query_poses, median_depth, rotation_disagreement

log = logging.getLogger(__name__)


def _config(cfg: Config) -> ColmapConfig:
    return cfg.colmap


@CAMERAS.register("colmap", requires=("pycolmap",), auto_priority=30)
class ColmapBackend:
    """RGB only: keyframe structure from motion (pycolmap bundle adjustment), plane-sweep depth; relative scale."""

    def __init__(self, cfg: Config):
        self.full_cfg = cfg
        self.cfg = _config(cfg)

    @classmethod
    def unsuitable(cls, info: SourceInfo, cfg: Config) -> str | None:
        return None  # decides per chunk (parallax, texture)

    def estimate(self, clip: Clip, tracks: Tracks, K: np.ndarray | None) -> Cameras:
        from ._sfm import SfmFailure

        base = dict(depth_source="colmap-planesweep", pose_source="colmap-sfm", scale="relative")
        try:
            return self._estimate(clip, tracks, K, base)
        except SfmFailure as e:
            return Cameras(ok=False, reason=e.reason, quality=e.quality, K=K, **base)
        except Exception as e:  # noqa: BLE001 - one chunk's crash must not lose the video: it becomes 2D
            # Not an expected failure (those are SfmFailure): a bug or a pycolmap problem. Say so loudly,
            # with the traceback, and mark the chunk, so it does not pass for an honest "no parallax".
            log.warning("colmap backend crashed on frames %d-%d; the chunk is written as 2D",
                        clip.chunk.start, clip.chunk.end, exc_info=True)
            why = f"{type(e).__name__}: {e}"
            return Cameras(ok=False, reason=f"structure from motion crashed ({why})", K=K,
                           quality={"backend_error": why}, **base)

    def _estimate(self, clip: Clip, tracks: Tracks, K: np.ndarray | None, base: dict) -> Cameras:
        from ..tracking.lk import gray_frames
        from ._sfm import SfmFailure, reconstruct

        rest = at_rest(clip, tracks)
        if rest is not None:
            raise SfmFailure(f"no parallax: the camera is at rest ({rest:.0%} of the first query grid's points seen "
                             f"throughout stay within {REST_PX:g} px of where they start)",
                             {"camera_at_rest_frac": round(rest, 3)})
        c = self.cfg
        pc = self.full_cfg.camera
        W, H = clip.size
        T = clip.frames.shape[0]
        gray = gray_frames(clip)
        if c.downscale < 0:
            from dataclasses import replace

            c = replace(c, downscale=0 if max(W, H) <= 400 else 1)
        # Structure from motion on every k-th frame (the feature tracks are the main cost); the
        # frames in between are registered afterwards by PnP of the static grid points.
        stride = c.frame_stride if c.frame_stride > 0 else max(1, min(int(round(clip.fps / 10.0)), T // 24))
        sub = np.arange(0, T, stride)
        if sub[-1] != T - 1:
            sub = np.append(sub, T - 1)
        # Context frames after the chunk (Clip.after) join the reconstruction, still referenced on the
        # chunk's first frame: a chunk in which the camera moves little gains their parallax.
        ctx = [] if clip.after is None else [cv2.cvtColor(f, cv2.COLOR_RGB2GRAY) for f in clip.after[stride - 1::stride]]
        sfm, ft = reconstruct([gray[i] for i in sub] + ctx, W, H, K, c)
        q = dict(sfm.quality)
        q["sfm_frame_stride"] = int(stride)
        q["sfm_context_frames"] = len(ctx)
        poses = np.full((T, 4, 4), np.nan)
        poses[sub] = sfm.cam_from_world[: len(sub)]
        Kest = sfm.K
        good = np.all(np.isfinite(poses.reshape(T, -1)), axis=1)
        q["registered_frac_sfm"] = float(good[sub].mean())

        # Relative scale: median reference-frame depth of the static sparse points = 1.
        z0 = sfm.points[:, 2]
        seen0 = ft.vis[0, sfm.point_tracks] & (z0 > 0)
        if seen0.sum() < 10:
            seen0 = z0 > 0
        if not seen0.any():
            raise SfmFailure("no reconstructed point in front of the reference camera", q)
        s = float(np.median(z0[seen0]))
        poses[:, :3, 3] /= s
        pts = sfm.points / s
        q["scale_note"] = "relative: median static reference depth = 1"
        # Frames in between: PnP of the static grid points (classified on the SfM frames).
        if stride > 1 and good[sub].mean() >= c.min_registered:
            zero = np.zeros((H, W), np.float32)
            cls = classify_grid(tracks, poses, good, Kest, zero, c)
            poses, good, reg = register_frames(tracks, poses, good, Kest, cls["X_ref"], cls["static"], c)
            q["frame_reproj_px_between"] = reg
        q["registered_frac"] = float(good.mean())
        # The rotations against the image motion between consecutive frames' grid tracks (_checks.py).
        z_med = np.array([median_depth(poses[t], pts) if good[t] else np.nan for t in range(T)])
        dis = rotation_disagreement(tracks.uv, tracks.vis, poses, good, Kest, np.nan_to_num(z_med, nan=1.0),
                                    c.ransac_px, max_points=c.max_pnp_points)
        if np.isfinite(dis).sum() >= 5:
            q["rotation_disagreement_p90_deg"] = round(float(np.nanpercentile(dis, 90)), 3)

        gates = []
        if q["registered_frac"] < c.min_registered:
            gates.append(f"camera pose found for only {q['registered_frac']:.0%} of frames (needs {c.min_registered:.0%})")
        if q.get("ba_reproj_px") is None or q["ba_reproj_px"] > c.max_ba_reproj_px:
            gates.append(f"reprojection error {q.get('ba_reproj_px')} px > {c.max_ba_reproj_px} px")
        if q.get("rotation_disagreement_p90_deg", 0.0) > pc.max_rotation_disagreement_deg:
            gates.append(f"the camera rotations disagree with the image motion (by "
                         f"{q['rotation_disagreement_p90_deg']:.2f} deg or more in a tenth of the frame steps; "
                         f"at most {pc.max_rotation_disagreement_deg} deg): the reconstruction is not trusted")
        if q["parallax_deg"] < c.min_parallax_deg:
            gates.append(f"no parallax: the camera does not translate enough to recover depth (median "
                         f"triangulation angle {q['parallax_deg']:.2f} deg < {c.min_parallax_deg:.1f} deg)")
        if gates:
            return Cameras(ok=False, reason="; ".join(gates), quality=q, K=Kest, **base)

        # Dense depth by plane sweep against posed neighbours with parallax: the reference frame's,
        # and that of every other query frame (each triplet's depth.png is its own frame's).
        depth = np.zeros((T, H, W), np.float32)  # only the query frames are dense
        for t in clip.queries:
            if good[t]:
                depth[t], nb = _dense_at(t, gray, poses, good, pts, seen0 if t == 0 else None, Kest, c)
                if t == 0:
                    q["stereo_neighbours"] = [int(j) for j in nb]
        dense = depth[0]
        q["dense_fill"] = float((dense > 0).mean())
        # Check the dense map against the sparse points.
        uv0 = geo.project(pts[seen0], Kest)
        zd = geo.sample_depth(dense, uv0[:, :2], 0.05)
        ok = np.isfinite(zd)
        if ok.sum():
            q["dense_vs_sparse_rel_err"] = float(np.median(np.abs(zd[ok] - uv0[ok, 2]) / uv0[ok, 2]))

        # Each query frame's depth map against the sparse points, before any grid point takes its depth.
        why = check_query_depth(clip, poses, depth, pts, Kest, c, pc, q)
        cls = classify_grid(tracks, poses, good, Kest, dense, c, moving=True, births=query_births(clip, tracks))
        zpts, info = grid_point_depth(tracks, poses, good, Kest, cls, c)
        q.update(info)
        # the reference grid: the points queried in frame 0 (later query frames' grids are stacked
        # after it; the pipeline checks each triplet's own fill)
        n_fill = float(np.isfinite(zpts[0, tracks.vis[0]]).mean()) if tracks.vis[0].any() else 0.0
        q["point_depth_fill_ref"] = n_fill
        if n_fill < pc.min_depth_fill:
            return Cameras(ok=False, K=Kest, quality=q, **base,
                           reason=f"depth found for only {n_fill:.0%} of grid points in the reference frame")
        q["query_2d"] = {**why, **check_query_poses(clip, tracks, poses, Kest, cls, c, q)}
        return Cameras(ok=True, K=Kest, cam_from_ref=poses, depth=depth, point_depth=zpts, quality=q, **base)


def _dense_at(t: int, gray, poses, good, pts, seen, K, c: ColmapConfig) -> tuple[np.ndarray, list[int]]:
    """Plane-sweep depth (H, W) of frame t (0 = unknown) and the neighbours used, with the poses
    rebased on t; the depth range from the sparse points seen in front of t (``seen``: those of them
    to use, default all)."""
    from ._stereo import plane_sweep

    P = poses @ geo.invert(poses[t])
    z = geo.transform(poses[t], pts)[:, 2]
    m = (z > 0) if seen is None else seen & (z > 0)
    zs = z[m] if m.sum() >= 10 else z[z > 0]
    H, W = gray[0].shape[:2]
    if not len(zs):
        return np.zeros((H, W), np.float32), []
    zmin, zmax = float(np.percentile(zs, 1)) * 0.7, float(np.percentile(zs, 99)) * 1.4
    nb = _stereo_neighbours(P, good, np.median(zs), c, ref=t)
    if not nb:
        return np.zeros((H, W), np.float32), []
    dense, _ = plane_sweep(gray[t], [gray[j] for j in nb], K, [P[j] for j in nb], zmin, zmax, c,
                           planes=c.stereo_planes if t == 0 else c.stereo_query_planes)
    return dense, nb


def _stereo_neighbours(poses, good, zmed, c: ColmapConfig, ref: int = 0) -> list[int]:
    """Frames whose baseline to frame ``ref`` (poses rebased on it) subtends about k * stereo_angle_deg
    at the median depth."""
    idx = np.array([j for j in np.flatnonzero(good) if j != ref], int)
    if not len(idx):
        return []
    centres = geo.camera_centres(poses[idx])
    ang = np.degrees(np.arctan2(np.linalg.norm(centres, axis=1), zmed))
    out = []
    for k in range(1, c.stereo_neighbours + 1):
        tgt = k * c.stereo_angle_deg
        j = int(np.argmin(np.abs(ang - tgt)))
        if ang[j] >= 0.5 * c.stereo_angle_deg and int(idx[j]) not in out:
            out.append(int(idx[j]))
    return out


def _frames(poses: np.ndarray, good: np.ndarray) -> np.ndarray:
    Rt = np.where(good[:, None, None], np.nan_to_num(poses[:, :3]), 0)
    Rt[~good] = np.hstack([np.eye(3), np.zeros((3, 1))])  # harmless: never used (vis False)
    return Rt


# A later query grid's moving point needs this much angle (deg) in its consistent prefix. Its grid
# often starts while an object is already moving, and a motion along the epipolar lines stays within
# the prefix test's 1 px for a while: on the synthetic orbit at 2 deg such prefixes put two later
# grids' box points 19 and 61 % off in depth (230-320 point-steps), at 3 deg they stay without
# depth; redkitchen's later grids (drifting tracks on plain cabinet fronts) keep their depth at 3
# deg, not at 4 (docs/colmap.md).
LATER_PREFIX_DEG = 3.0


def query_births(clip: Clip, tracks: Tracks) -> np.ndarray:
    """(N,) the query frame each stacked grid column was queried in (``clip.queries``, grid after grid)."""
    N = tracks.vis.shape[1]
    qs = np.asarray(clip.queries or (0,), int)
    if N % len(qs):
        return np.zeros(N, int)
    return np.repeat(qs, N // len(qs))


def classify_grid(tracks: Tracks, poses: np.ndarray, good: np.ndarray, K: np.ndarray, dense: np.ndarray,
                  c: ColmapConfig, moving: bool = False, births: np.ndarray | None = None) -> dict:
    """Static or moving, and the reference-frame 3D position, of every tracked grid point.

    Static: the multi-view DLT of the track with the known poses, re-triangulated on its inlier
    observations (reprojection < ``point_reproj_px``), is static when at least ``static_inlier_frac``
    of its observations are inliers and none is further than ``static_max_px`` (long LK tracks drift
    by a few pixels; a moving object's track leaves the camera model by tens). The dense reference
    depth, lifted, replaces the triangulation when it passes the same test (a patch matched in 3-4
    views is more accurate than a drifting track). With ``moving``: the others that are seen in their
    query frame (``births``, (N,); 0 for all without) are moving; their reference 3D is the DLT of the
    longest prefix of the track from that frame on that is still consistent (the object has not moved
    yet), else (the reference grid only) the dense depth. A later query grid's prefix DLT needs
    ``LATER_PREFIX_DEG`` of angle.
    """
    from ._sfm import centres_of, max_angle_deg, normalised, reproj_errors, triangulate

    uv = tracks.uv.astype(np.float64)
    T, N = tracks.vis.shape
    vis = tracks.vis & good[:, None] & np.all(np.isfinite(uv), -1)
    Rt = _frames(poses, good)
    xn = normalised(uv, K)
    centres = centres_of(Rt)
    tt = np.arange(T)[:, None]
    n_vis = np.maximum(vis.sum(0), 1)

    def robust_test(X, m):
        err, z = reproj_errors(Rt, K, np.nan_to_num(X), uv)
        inl = m & (err < c.point_reproj_px) & (z > 0)
        worst = np.where(m, np.where(z > 0, err, np.inf), 0).max(0)
        ok = np.isfinite(X[:, 0]) & (inl.sum(0) >= c.static_inlier_frac * n_vis) & (worst < c.static_max_px)
        return ok, inl

    X = triangulate(Rt, xn, vis)
    _, inl = robust_test(X, vis)
    X = triangulate(Rt, xn, inl)  # again on the inliers only
    ok, inl = robust_test(X, vis)
    ang = max_angle_deg(centres, np.nan_to_num(X), inl)
    static = ok & (ang >= c.point_min_angle_deg)
    # Dense reference depth, lifted, tested against the whole track.
    if (dense > 0).any():
        zd = geo.sample_depth(dense, uv[0], 0.05)
    else:
        zd = np.full(N, np.nan)
    Xd = geo.lift(uv[0], zd, K)
    ok_d, _ = robust_test(np.where(np.isfinite(zd)[:, None], Xd, np.nan), vis)
    use_d = ok_d & vis[0]
    static_tri = static & ~use_d
    X_ref = np.where(static_tri[:, None], X, np.nan)
    X_ref[use_d] = Xd[use_d]
    static_all = static_tri | use_d
    out = dict(X_ref=X_ref, static=static_all, static_tri=static_tri, static_dense=use_d, ang=ang,
               moving=np.zeros(N, bool), prefix=np.full(N, T - 1), vis=vis)
    if not moving:
        return out

    def consistent(last: np.ndarray):
        # only the candidate moving points' columns (the other query grids' columns never are)
        Xc, ok, a = np.full((N, 3), np.nan), np.zeros(N, bool), np.zeros(N)
        j = np.flatnonzero(mov)
        if not len(j):
            return Xc, ok, a
        m = vis[:, j] & (tt <= last[None, j])
        Xc[j] = triangulate(Rt, xn[:, j], m)
        err, z = reproj_errors(Rt, K, np.nan_to_num(Xc[j]), uv[:, j])
        bad = np.where(m, ~(err < c.moving_prefix_px) | ~(z > 0), False).any(0)
        a[j] = max_angle_deg(centres, np.nan_to_num(Xc[j]), m)
        ok[j] = ~bad & np.isfinite(Xc[j, 0])
        return Xc, ok, a

    last_vis = np.where(vis.any(0), T - 1 - np.argmax(vis[::-1], axis=0), 0)
    birth = np.zeros(N, int) if births is None else np.asarray(births, int)
    later = birth > 0
    # Moving: longest consistent prefix from the query frame on (binary search per point, vectorised).
    mov = ~static_all & vis[birth, np.arange(N)]
    lo = birth.copy()  # known consistent up to lo (a single view always is)
    hi = np.maximum(last_vis, lo)  # first frame known inconsistent (or the end)
    min_deg = np.where(later, max(LATER_PREFIX_DEG, c.point_min_angle_deg), c.point_min_angle_deg)
    Xp = np.full((N, 3), np.nan)
    for _ in range(int(np.ceil(np.log2(max(T, 2)))) + 1):
        mid = (lo + hi + 1) // 2
        Xm, okm, angm = consistent(mid)
        okm &= mov
        good_m = okm & (angm >= min_deg)
        Xp[good_m] = Xm[good_m]
        lo = np.where(okm, mid, lo)
        hi = np.where(okm | ~mov, hi, mid - 1)
        hi = np.maximum(hi, lo)
    has_p = mov & np.isfinite(Xp[:, 0])
    X_ref[has_p] = Xp[has_p]
    from_dense = mov & ~later & ~has_p & np.isfinite(zd)
    X_ref[from_dense] = Xd[from_dense]
    out.update(X_ref=X_ref, moving=mov, prefix=np.where(mov, lo, T - 1), moving_prefix_dlt=has_p,
               moving_dense=from_dense, zd=zd, Xd=Xd, birth=birth)
    return out


def register_frames(tracks: Tracks, poses: np.ndarray, good: np.ndarray, K: np.ndarray, X_ref: np.ndarray,
                    static: np.ndarray, c: ColmapConfig) -> tuple[np.ndarray, np.ndarray, float | None]:
    """Poses of the frames without one: PnP of the static grid points (reference 3D) against their
    tracked pixels. Returns (poses, good, median reprojection error px)."""
    poses, good = poses.copy(), good.copy()
    uv = tracks.uv.astype(np.float64)
    fin = static & np.isfinite(X_ref[:, 0])
    errs = []
    for t in np.flatnonzero(~good):
        m = np.flatnonzero(fin & tracks.vis[t] & np.isfinite(uv[t, :, 0]))
        if len(m) > c.max_pnp_points:  # many query grids: an even subset (over grids and the image) is enough
            m = m[np.linspace(0, len(m) - 1, c.max_pnp_points).round().astype(int)]
        pose, _, err = geo.pnp_refined(X_ref[m], uv[t, m], K, c.ransac_px * 2, c.min_pnp_points)
        if pose is not None and err <= c.max_frame_reproj_px * 2:
            poses[t] = pose
            good[t] = True
            errs.append(err)
    return poses, good, (float(np.median(errs)) if errs else None)


def grid_point_depth(tracks: Tracks, poses: np.ndarray, good: np.ndarray, K: np.ndarray, cls: dict,
                     c: ColmapConfig) -> tuple[np.ndarray, dict]:
    """Depth (T, N) of every tracked query point in every frame (NaN = unknown), from
    :func:`classify_grid`'s reference 3D: static points are fixed in the world; each query grid's
    moving points are one cluster that moves rigidly, one motion per frame (PnP RANSAC of its
    reference points against their tracked pixels), after the prefix in which each point is still
    static."""
    uv = tracks.uv.astype(np.float64)
    T, N = tracks.vis.shape
    vis = cls["vis"]
    Rt = _frames(poses, good)
    X_ref, static_all, moving, prefix = cls["X_ref"], cls["static"], cls["moving"], cls["prefix"]
    z = np.full((T, N), np.nan)
    pc = np.einsum("tij,nj->tni", Rt[:, :, :3], np.nan_to_num(X_ref)) + Rt[:, None, :, 3]
    fin = np.isfinite(X_ref[:, 0])
    stat_z = np.where(fin[None] & vis, pc[..., 2], np.nan)
    z[:, static_all] = stat_z[:, static_all]
    mv_all = np.flatnonzero(moving & fin)
    birth = cls.get("birth", np.zeros(N, int))
    n_pnp = 0
    for b in np.unique(birth[mv_all]):  # each query grid's moving points are a cluster of their own
        mv = mv_all[birth[mv_all] == b]
        z[:, mv], n = _cluster_depth(mv, uv, vis, prefix, X_ref, Rt, K, c)
        n_pnp += n
    z[~vis] = np.nan
    st = cls["static_tri"]
    info = {
        "grid_static": int(static_all.sum()),
        "grid_static_triangulated": int(st.sum()),
        "grid_static_dense": int(cls["static_dense"].sum()),
        "grid_moving": int(moving.sum()),
        "grid_moving_with_depth": int(len(mv_all)),
        "moving_pnp_frames": n_pnp,
        "grid_tri_angle_deg": float(np.median(cls["ang"][st])) if st.any() else 0.0,
    }
    return z, info


def _cluster_depth(mv: np.ndarray, uv: np.ndarray, vis: np.ndarray, prefix: np.ndarray, X_ref: np.ndarray,
                   Rt: np.ndarray, K: np.ndarray, c: ColmapConfig) -> tuple[np.ndarray, int]:
    """Depth (T, len(mv)) of one moving cluster ``mv`` and its number of PnP'd frames."""
    from ._sfm import normalised, reproj_errors, triangulate

    T = len(uv)
    tt = np.arange(T)[:, None]
    in_prefix = (tt <= prefix[None])[:, mv]
    vis_m = vis[:, mv]
    Xm = X_ref[mv].copy()
    n_pnp = 0
    if len(mv) >= 6:
        # The moving cluster in its own (reference-frame) coordinates: alternate the per-frame rigid
        # motion (PnP of the cluster) with a re-triangulation of every point from all its inlier
        # frames seen through those motions; the scale (about the reference camera, which leaves frame
        # 0 unchanged) is fixed by the prefix frames where the points are still static. A later grid's
        # cluster has its own query frame in its prefix, which that scale moves: ``moving_iters`` is
        # off by default and was measured on the reference grid only.
        for it in range(c.moving_iters + 1):
            M, inl = _cluster_motion(Xm, uv[:, mv], vis_m, in_prefix, Rt, K)
            n_pnp = int(np.isfinite(M[:, 0, 0]).sum())
            if it == c.moving_iters:
                break
            ok_t = np.isfinite(M[:, 0, 0])
            m = inl & ok_t[:, None]
            Mz = np.where(ok_t[:, None, None], np.nan_to_num(M), Rt)
            Xn = triangulate(Mz, normalised(uv[:, mv], K), m)
            err, zz = reproj_errors(Mz, K, np.nan_to_num(Xn), uv[:, mv])
            good_n = np.isfinite(Xn[:, 0]) & np.where(m, (err < c.point_reproj_px) & (zz > 0), True).all(0) & (m.sum(0) >= 3)
            Xm[good_n] = Xn[good_n]
            Xm = Xm * _prefix_scale(Xm, uv[:, mv], in_prefix & vis_m, Rt, K)
        p = np.einsum("tij,nj->tni", np.nan_to_num(M[:, :, :3]), Xm) + np.nan_to_num(M[:, None, :, 3])
        zm = np.where(inl & np.isfinite(M[:, :1, 0]), p[..., 2], np.nan)
    else:
        pcm = np.einsum("tij,nj->tni", Rt[:, :, :3], np.nan_to_num(Xm)) + Rt[:, None, :, 3]
        zm = np.where(in_prefix & vis_m, pcm[..., 2], np.nan)
    return zm, n_pnp


def _cluster_motion(X: np.ndarray, uv: np.ndarray, vis: np.ndarray, in_prefix: np.ndarray, Rt: np.ndarray,
                    K: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per-frame cluster_from_... 3x4 motion (NaN where unknown) and inlier mask (T, n) of the moving
    points ``X`` (reference frame): the camera pose where every visible point is still in its static
    prefix, else PnP (from the previous frame's motion, RANSAC when that does not fit)."""
    T, n = vis.shape
    M = np.full((T, 3, 4), np.nan)
    inl = np.zeros((T, n), bool)
    prev = None
    for t in range(T):
        sel = np.flatnonzero(vis[t])
        if len(sel) and in_prefix[t, sel].all():
            M[t] = Rt[t]
        elif len(sel) >= 6:
            # From the previous frame's motion when at least 60 % of the points still fit it (the
            # object moves smoothly), else RANSAC; one refinement, as the inliers are re-collected below.
            pose, _, _ = geo.pnp_refined(X[sel], uv[t, sel], K, 3.0, 6, confidence=0.99, rounds=1, init=prev,
                                         init_frac=0.6)
            if pose is not None:
                M[t] = pose[:3]
        if np.isfinite(M[t, 0, 0]):
            pp = X @ M[t, :, :3].T + M[t, :, 3]
            with np.errstate(divide="ignore", invalid="ignore"):
                e = np.linalg.norm(pp[:, :2] / pp[:, 2:] * [K[0, 0], K[1, 1]] + K[:2, 2] - uv[t], axis=1)
            inl[t] = vis[t] & (e < 3.0) & (pp[:, 2] > 0)
            prev = M[t]
    return M, inl


def _prefix_scale(X: np.ndarray, uv: np.ndarray, m: np.ndarray, Rt: np.ndarray, K: np.ndarray) -> float:
    """The one factor s (about the reference camera) that best explains the static-prefix observations
    ``m`` of the cluster points ``s * X`` (robust: truncated squared pixel error)."""
    from ._sfm import reproj_errors

    if m[1:].sum() < 10:
        return 1.0
    best, best_c = 1.0, np.inf
    for lo, hi in ((0.5, 2.0), (None, None)):
        grid = np.geomspace(lo, hi, 41) if lo else best * np.geomspace(0.96, 1.04, 21)
        for s in grid:
            err, z = reproj_errors(Rt, K, X * s, uv)
            cost = np.where(m, np.minimum(np.nan_to_num(err, nan=9.0), 3.0) ** 2, 0).sum()
            if cost < best_c:
                best, best_c = float(s), cost
    return best
