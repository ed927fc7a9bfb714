"""Keyframe structure-from-motion for the COLMAP backend: LK tracks in, poses and sparse points out.

Correspondences come from corner tracks (Lucas-Kanade, forward-backward checked, at half resolution)
instead of SIFT matching: consecutive frames of a video are matched for free and a track's identity
is the match. Keyframes are chosen by parallax (median track displacement since the last keyframe);
a calibrated two-view initialisation, incremental PnP + triangulation over the keyframes and
pycolmap's bundle adjustment (focal length refined unless K is given) give the keyframe poses; the
frames in between are registered by PnP against the bundle-adjusted points. Points whose tracks
disagree with the camera-motion model (moving objects) are dropped by RANSAC and by their
reprojection error after adjustment.

Poses are ``cam_from_world`` 4x4 with world = the first frame's camera (the chunk's reference).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field

import cv2
import numpy as np

from .. import geometry as geo
from ..tracking.lk import lk_fb

log = logging.getLogger(__name__)


class SfmFailure(Exception):
    """A reconstruction that cannot be trusted; the message is the user-facing reason."""

    def __init__(self, reason: str, quality: dict | None = None):
        super().__init__(reason)
        self.reason = reason
        self.quality = quality or {}


@dataclass
class FeatureTracks:
    """Corner tracks over a clip: ``uv`` (T, M, 2) full-resolution pixels, NaN where not tracked."""

    uv: np.ndarray
    keyframes: list[int]

    @property
    def vis(self) -> np.ndarray:
        return np.isfinite(self.uv[..., 0])


@dataclass
class SfmResult:
    K: np.ndarray
    cam_from_world: np.ndarray  # (T, 4, 4), NaN where not registered; [0] = identity
    points: np.ndarray  # (P, 3) static points in the world (= reference camera) frame
    point_tracks: np.ndarray  # (P,) index of the feature track each point comes from
    keyframes: list[int]
    quality: dict = field(default_factory=dict)


# ----------------------------------------------------------------------------------------------
# Tracks


def build_tracks(gray: list[np.ndarray], cc) -> FeatureTracks:
    """Track corners through ``gray`` (full-resolution grey frames) at 1/2^downscale resolution.

    New corners are detected at every keyframe (where the tracked set runs low, away from live
    tracks). A frame becomes a keyframe when the median displacement of the tracks alive since the
    last keyframe exceeds ``cc.keyframe_px`` (full-resolution pixels) or too few of them survive.
    """
    s = 2.0 ** cc.downscale
    small = [cv2.resize(g, None, fx=1 / s, fy=1 / s, interpolation=cv2.INTER_AREA) for g in gray] if s > 1 else gray
    T = len(small)
    h, w = small[0].shape
    min_dist = max(3, int(cc.min_corner_distance / s))
    per_frame_ids: list[np.ndarray] = []
    per_frame_uv: list[np.ndarray] = []
    next_id = 0

    def detect(img, existing):
        nonlocal next_id
        need = cc.max_tracks - len(existing)
        if need < cc.max_tracks // 4:
            return np.zeros((0, 2), np.float32), np.zeros(0, np.int64)
        mask = np.full((h, w), 255, np.uint8)
        for x, y in existing:
            cv2.circle(mask, (int(x), int(y)), min_dist, 0, -1)
        c = cv2.goodFeaturesToTrack(img, need, 0.01, min_dist, mask=mask, blockSize=5)
        if c is None:
            return np.zeros((0, 2), np.float32), np.zeros(0, np.int64)
        c = c.reshape(-1, 2).astype(np.float32)
        ids = np.arange(next_id, next_id + len(c))
        next_id += len(c)
        return c, ids

    uv, ids = detect(small[0], np.zeros((0, 2)))
    keyframes = [0]
    kf_uv = dict(zip(ids.tolist(), uv))
    per_frame_ids.append(ids.copy())
    per_frame_uv.append(uv.copy())
    for t in range(1, T):
        if len(uv):
            fwd, ok = lk_fb(small[t - 1], small[t], uv, cc.lk_window, 3, cc.fb_max_px / s, iters=20, eps=0.03)
            ok &= (fwd[:, 0] >= 0) & (fwd[:, 1] >= 0) & (fwd[:, 0] <= w - 1) & (fwd[:, 1] <= h - 1)
            uv, ids = fwd[ok], ids[ok]
        # Keyframe test: displacement of the tracks alive since the last keyframe.
        common = [i for i, x in enumerate(ids.tolist()) if x in kf_uv]
        n_kf = max(1, len(kf_uv))
        if common:
            d = np.linalg.norm(uv[common] - np.array([kf_uv[x] for x in ids[common].tolist()]), axis=1)
            disp = float(np.median(d)) * s
        else:
            disp = np.inf
        if disp > cc.keyframe_px or len(common) < cc.keyframe_min_survive * n_kf or t == T - 1:
            if t != T - 1 or disp > 0.3 * cc.keyframe_px:
                keyframes.append(t)
            new_uv, new_ids = detect(small[t], uv)
            uv = np.concatenate([uv, new_uv])
            ids = np.concatenate([ids, new_ids])
            kf_uv = dict(zip(ids.tolist(), uv))
        per_frame_ids.append(ids.copy())
        per_frame_uv.append(uv.copy())
    M = next_id
    out = np.full((T, M, 2), np.nan, np.float32)
    for t in range(T):
        out[t, per_frame_ids[t]] = (per_frame_uv[t] + 0.5) * s - 0.5
    return FeatureTracks(uv=out, keyframes=keyframes)


# ----------------------------------------------------------------------------------------------
# Geometry helpers


def triangulate(P: np.ndarray, xn: np.ndarray, m: np.ndarray) -> np.ndarray:
    """Batched multi-view DLT. ``P`` (T, 3, 4) normalised cameras [R|t], ``xn`` (T, N, 2) normalised
    image coordinates, ``m`` (T, N) which observations to use -> (N, 3) (NaN with < 2 views)."""
    # Only the used observations are gathered: with many query grids most (t, n) pairs are unused
    # (a grid starts at its query frame), and the normal equations are summed per point by bincount.
    N = m.shape[1]
    ti, ni = np.nonzero(m)
    x = np.nan_to_num(xn[ti, ni])
    Pi = P[ti]
    r1 = x[:, 0, None] * Pi[:, 2] - Pi[:, 0]  # (K, 4)
    r2 = x[:, 1, None] * Pi[:, 2] - Pi[:, 1]
    A = np.empty((N, 4, 4))
    for i in range(4):
        for j in range(i, 4):
            A[:, i, j] = A[:, j, i] = np.bincount(ni, r1[:, i] * r1[:, j] + r2[:, i] * r2[:, j], minlength=N)
    _, vec = np.linalg.eigh(A)
    X = vec[:, :, 0]
    with np.errstate(divide="ignore", invalid="ignore"):
        X = X[:, :3] / X[:, 3:]
    X[m.sum(0) < 2] = np.nan
    return X


def reproj_errors(Rt: np.ndarray, K: np.ndarray, X: np.ndarray, uv: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Pixel errors (T, N) and depths (T, N) of points ``X`` (N, 3) in cameras ``Rt`` (T, 3, 4)."""
    pc = X @ Rt[:, :, :3].transpose(0, 2, 1) + Rt[:, None, :, 3]  # (T, N, 3); matmul, not einsum: 8x faster
    z = pc[..., 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        u = K[0, 0] * pc[..., 0] / z + K[0, 2]
        v = K[1, 1] * pc[..., 1] / z + K[1, 2]
    err = np.hypot(u - uv[..., 0], v - uv[..., 1])
    return err, z


def max_angle_deg(centres: np.ndarray, X: np.ndarray, m: np.ndarray) -> np.ndarray:
    """Largest angle (deg) between the rays of observations ``m`` (T, N) of points ``X`` (N, 3)
    and the ray of each point's first observation (T cameras with ``centres`` (T, 3))."""
    rays = X[None] - centres[:, None]  # (T, N, 3)
    rays /= np.linalg.norm(rays, axis=-1, keepdims=True) + 1e-12
    first = np.argmax(m, axis=0)
    r0 = rays[first, np.arange(X.shape[0])]
    c = np.clip((rays * r0).sum(-1), -1, 1)
    ang = np.degrees(np.arccos(c))
    ang[~m] = 0
    return ang.max(0)


def normalised(uv: np.ndarray, K: np.ndarray) -> np.ndarray:
    return np.stack([(uv[..., 0] - K[0, 2]) / K[0, 0], (uv[..., 1] - K[1, 2]) / K[1, 1]], -1)


def centres_of(Rt: np.ndarray) -> np.ndarray:
    return -np.einsum("tji,tj->ti", Rt[:, :, :3], Rt[:, :, 3])


# ----------------------------------------------------------------------------------------------
# Bundle adjustment with pycolmap


def bundle_adjust(K: np.ndarray, W: int, H: int, Rt: dict[int, np.ndarray], X: dict[int, np.ndarray],
                  obs: np.ndarray, refine_focal: bool, iters: int = 50) -> tuple[np.ndarray, dict, dict]:
    """Jointly refine keyframe poses ``Rt`` (frame -> 3x4), points ``X`` (track -> xyz) and, when
    ``refine_focal``, the shared focal length, with pycolmap's (Ceres) bundle adjustment.
    ``obs`` (T, M, 2) holds the observations. Returns (K, Rt, X)."""
    from ..deps import import_pycolmap

    pycolmap = import_pycolmap()

    rec = pycolmap.Reconstruction()
    model = "SIMPLE_PINHOLE" if abs(K[0, 0] - K[1, 1]) < 1e-9 else "PINHOLE"
    params = [K[0, 0], K[0, 2], K[1, 2]] if model == "SIMPLE_PINHOLE" else [K[0, 0], K[1, 1], K[0, 2], K[1, 2]]
    cam = pycolmap.Camera(model=model, width=W, height=H, params=params, camera_id=1)
    rec.add_camera_with_trivial_rig(cam)
    frames = sorted(Rt)
    tids = np.array(sorted(X), dtype=np.int64)
    for f in frames:
        m = np.isfinite(obs[f, tids, 0])
        kp = np.where(m[:, None], obs[f, tids], -1.0).astype(np.float64)  # index = position in tids
        # Keypoints and principal point both in OpenCV's pixel convention (COLMAP's is +0.5 on both,
        # which cancels in the projection), so no shift is applied.
        im = pycolmap.Image(name=str(f), keypoints=kp, camera_id=1, image_id=f + 1)
        rec.add_image_with_trivial_frame(im, pycolmap.Rigid3d(Rt[f]))
    fr = np.array(frames)
    vis = np.isfinite(obs[fr][:, tids, 0])  # (F, P)
    pid_of = {}
    for j, tid in enumerate(tids.tolist()):
        elems = [pycolmap.TrackElement(int(fr[i]) + 1, j) for i in np.flatnonzero(vis[:, j])]
        if len(elems) >= 2:
            pid_of[tid] = rec.add_point3D(X[tid], pycolmap.Track(elems))
    opts = pycolmap.BundleAdjustmentOptions()
    opts.refine_focal_length = refine_focal
    opts.refine_principal_point = False
    opts.refine_extra_params = False
    opts.print_summary = False
    try:
        opts.ceres.solver_options.max_num_iterations = iters
        opts.ceres.solver_options.num_threads = 8
    except AttributeError:  # option layout differs between pycolmap versions
        pass
    # The adjuster directly, not pycolmap.bundle_adjustment: that wrapper prints a heading through
    # COLMAP's glog, which pycolmap 4's logging settings do not silence, into the progress display.
    # Same set-up as the wrapper: every image adjusted, gauge fixed by two camera poses.
    config = pycolmap.BundleAdjustmentConfig()
    for f in frames:
        config.add_image(f + 1)
    config.fix_gauge(pycolmap.BundleAdjustmentGauge.TWO_CAMS_FROM_WORLD)
    pycolmap.create_default_bundle_adjuster(opts, config, rec).solve()
    p = rec.cameras[1].params
    K2 = K.copy()
    if model == "SIMPLE_PINHOLE":
        K2[0, 0] = K2[1, 1] = p[0]
    else:
        K2[0, 0], K2[1, 1] = p[0], p[1]
    Rt2 = {f: np.asarray(rec.images[f + 1].cam_from_world().matrix()) for f in frames}
    X2 = dict(X)
    for tid, pid in pid_of.items():
        if rec.exists_point3D(pid):
            X2[tid] = np.asarray(rec.points3D[pid].xyz)
        else:  # dropped by the adjuster (degenerate): drop it here too
            X2.pop(tid, None)
    return K2, Rt2, X2


# ----------------------------------------------------------------------------------------------
# Reconstruction


def _two_view(uv_a, uv_b, K, thr):
    """Relative pose b_from_a, inlier mask and triangulated points (a's frame) of one pair."""
    E, mask = cv2.findEssentialMat(uv_a, uv_b, K, cv2.RANSAC, 0.999, thr)
    if E is None or E.shape != (3, 3):
        return None
    _, R, t, mask2 = cv2.recoverPose(E, uv_a, uv_b, K, mask=mask.copy())
    inl = mask2.reshape(-1) > 0
    Rt = np.stack([np.hstack([np.eye(3), np.zeros((3, 1))]), np.hstack([R, t.reshape(3, 1)])])
    xn = normalised(np.stack([uv_a, uv_b]).astype(np.float64), K)
    m = np.stack([inl, inl])
    X = triangulate(Rt, xn, m)
    ang = max_angle_deg(centres_of(Rt), X, m)
    return Rt[1], inl, X, ang


def parallax_probe(ft: FeatureTracks, K: np.ndarray, cc) -> dict:
    """Two-view parallax of frame 0 against each keyframe: inliers, median triangulation angle and the
    fraction a homography explains (pure rotation / no translation / a plane)."""
    T = ft.uv.shape[0]
    cands = [k for k in ft.keyframes[1:]] or ([T - 1] if T > 1 else [])
    if T > 1 and T - 1 not in cands:
        cands.append(T - 1)
    res = []
    for k in cands:
        m = ft.vis[0] & ft.vis[k]
        if m.sum() < cc.min_init_points:
            res.append({"frame": k, "points": int(m.sum()), "angle": 0.0, "h_ratio": 1.0, "ok": False})
            continue
        a, b = ft.uv[0, m].astype(np.float64), ft.uv[k, m].astype(np.float64)
        two = _two_view(a, b, K, cc.ransac_px)
        _, hm = cv2.findHomography(a, b, cv2.RANSAC, cc.ransac_px)
        h_ratio = float(hm.mean()) if hm is not None else 0.0
        if two is None:
            res.append({"frame": k, "points": int(m.sum()), "angle": 0.0, "h_ratio": h_ratio, "ok": False})
            continue
        Rt, inl, X, ang = two
        good = inl & np.isfinite(X[:, 2]) & (X[:, 2] > 0)
        angle = float(np.median(ang[good])) if good.sum() else 0.0
        res.append({"frame": k, "points": int(m.sum()), "inliers": int(good.sum()), "angle": angle,
                    "h_ratio": h_ratio, "ok": True, "Rt": Rt, "mask": m, "inl": inl})
    return {"pairs": res}


def reconstruct(gray: list[np.ndarray], W: int, H: int, K0: np.ndarray | None, cc) -> tuple[SfmResult, FeatureTracks]:
    """Poses for every frame and the static sparse points, or :class:`SfmFailure`."""
    T = len(gray)
    quality: dict = {}
    if T < cc.min_frames:
        raise SfmFailure(f"too few frames for structure from motion ({T} < {cc.min_frames})",
                         {"frames": T})
    ft = build_tracks(gray, cc)
    obs = ft.uv
    vis = ft.vis
    quality["feature_tracks"] = int(obs.shape[1])
    quality["keyframes"] = len(ft.keyframes)
    n0 = int(vis[0].sum())
    if n0 < cc.min_init_points:
        raise SfmFailure(f"too few trackable features ({n0} corners in the reference frame, needs "
                         f"{cc.min_init_points}): a textureless view", quality)
    fixed_K = K0 is not None
    K = np.array(K0, dtype=np.float64) if fixed_K else np.array(
        [[cc.focal_prior * max(W, H), 0, (W - 1) / 2], [0, cc.focal_prior * max(W, H), (H - 1) / 2], [0, 0, 1]])

    # Two-view initialisation: frame 0 and the first keyframe with enough parallax.
    probe = parallax_probe(ft, K, cc)["pairs"]
    ok_pairs = [p for p in probe if p["ok"] and p.get("inliers", 0) >= cc.min_init_points]
    best = max((p["angle"] for p in ok_pairs), default=0.0)
    quality["init_parallax_deg"] = round(best, 3)
    h_best = min((p["h_ratio"] for p in ok_pairs if p["angle"] >= 0.5 * best), default=1.0)
    quality["homography_inlier_ratio"] = round(h_best, 3)
    if best < cc.min_parallax_deg or (h_best > cc.max_homography_ratio and best < cc.init_parallax_deg * 2):
        why = (f"median triangulation angle {best:.2f} deg < {cc.min_parallax_deg:.1f} deg"
               if best < cc.min_parallax_deg else
               f"a homography explains {h_best:.0%} of the motion: rotation without translation")
        raise SfmFailure(f"no parallax: the camera does not translate enough to recover depth ({why})", quality)
    init = next((p for p in ok_pairs if p["angle"] >= cc.init_parallax_deg), None) or max(ok_pairs, key=lambda p: p["angle"])
    k1 = init["frame"]
    Rt: dict[int, np.ndarray] = {0: np.hstack([np.eye(3), np.zeros((3, 1))]), k1: init["Rt"]}
    X: dict[int, np.ndarray] = {}

    def add_points(frames_new: list[int]) -> int:
        """Triangulate tracks without a point, seen in >= 2 registered frames (one of ``frames_new``)."""
        fr = np.array(sorted(Rt))
        P = np.stack([Rt[f] for f in fr])
        have = np.zeros(obs.shape[1], bool)
        have[list(X)] = True
        m = vis[fr]  # (F, M)
        cand = ~have & (m.sum(0) >= 2) & np.any(vis[frames_new], axis=0)
        idx = np.flatnonzero(cand)
        if not len(idx):
            return 0
        mm = m[:, idx]
        Xc = triangulate(P, normalised(obs[fr][:, idx].astype(np.float64), K), mm)
        err, z = reproj_errors(P, K, Xc, obs[fr][:, idx])
        err = np.where(mm, err, 0)
        zok = np.where(mm, z > 0, True).all(0)
        ang = max_angle_deg(centres_of(P), Xc, mm)
        good = np.isfinite(Xc[:, 0]) & zok & (err.max(0) < cc.ransac_px) & (ang >= cc.min_tri_angle_deg)
        for j in np.flatnonzero(good):
            X[int(idx[j])] = Xc[j]
        return int(good.sum())

    add_points([k1])
    if len(X) < cc.min_init_points:
        raise SfmFailure(f"two-view initialisation failed ({len(X)} points triangulated)", quality)
    K, Rt, X = bundle_adjust(K, W, H, Rt, X, obs, refine_focal=False)

    # Incremental registration of the remaining keyframes, in order of distance from the init pair.
    order = [k for k in ft.keyframes if k not in Rt]
    order = [k for k in order if k < k1][::-1] + [k for k in order if k > k1]
    since_ba = 0
    failed = []
    for k in order:
        tids = np.array([t for t in X if vis[k, t]], dtype=np.int64)
        if len(tids) < cc.min_pnp_points:
            failed.append(k)
            continue
        obj = np.stack([X[t] for t in tids])
        pose, inl, err = geo.pnp_refined(obj, obs[k, tids], K, cc.ransac_px * 2, cc.min_pnp_points)
        if pose is None:
            failed.append(k)
            continue
        Rt[k] = pose[:3]
        add_points([k])
        since_ba += 1
        if since_ba >= cc.ba_every:
            K, Rt, X = bundle_adjust(K, W, H, Rt, X, obs, refine_focal=not fixed_K, iters=20)
            since_ba = 0
    if len(Rt) < 2:
        raise SfmFailure("could not register keyframes", quality)

    # Global adjustment, outlier removal (moving points, bad tracks), adjustment again.
    K, Rt, X = bundle_adjust(K, W, H, Rt, X, obs, refine_focal=not fixed_K)
    for _ in range(2):
        X = _filter_points(K, Rt, X, obs, cc.max_point_reproj_px)
        K, Rt, X = bundle_adjust(K, W, H, Rt, X, obs, refine_focal=not fixed_K)

    # Re-express in frame 0's camera (the BA gauge may have moved it).
    P0 = np.vstack([Rt[0], [0, 0, 0, 1]])
    inv0 = np.linalg.inv(P0)
    Rt = {f: (np.vstack([p, [0, 0, 0, 1]]) @ inv0)[:3] for f, p in Rt.items()}
    X = {t: P0[:3, :3] @ x + P0[:3, 3] for t, x in X.items()}

    # In-between frames: PnP against the adjusted points (starting from the keyframe poses).
    tids = np.array(sorted(X), dtype=np.int64)
    Xa = np.stack([X[t] for t in tids]) if len(tids) else np.zeros((0, 3))
    poses = np.full((T, 4, 4), np.nan)
    reproj = []
    for t in range(T):
        if t in Rt:
            poses[t] = np.vstack([Rt[t], [0, 0, 0, 1]])
            continue
        m = vis[t, tids]
        pose, inl, err = geo.pnp_refined(Xa[m], obs[t, tids[m]], K, cc.ransac_px * 2, cc.min_pnp_points)
        if pose is not None and err <= cc.max_frame_reproj_px:
            poses[t] = pose
            reproj.append(err)
    poses[0] = np.eye(4)

    # Keyframe statistics.
    fr = np.array(sorted(Rt))
    P = np.stack([Rt[f] for f in fr])
    mm = vis[fr][:, tids]
    err, _ = reproj_errors(P, K, Xa, obs[fr][:, tids])
    ang = max_angle_deg(centres_of(P), Xa, mm) if len(tids) else np.zeros(0)
    quality.update(
        registered_keyframes=f"{len(Rt)}/{len(ft.keyframes)}",
        points3d=int(len(tids)),
        ba_reproj_px=float(np.median(err[mm])) if mm.any() else None,
        frame_reproj_px=float(np.median(reproj)) if reproj else None,
        parallax_deg=float(np.median(ang)) if len(ang) else 0.0,
        focal_px=float(K[0, 0]),
        focal_source="given" if fixed_K else "self-calibrated",
    )
    res = SfmResult(K=K, cam_from_world=poses, points=Xa, point_tracks=tids, keyframes=sorted(Rt), quality=quality)
    return res, ft


def _filter_points(K, Rt, X, obs, thr):
    fr = np.array(sorted(Rt))
    tids = np.array(sorted(X), dtype=np.int64)
    P = np.stack([Rt[f] for f in fr])
    Xa = np.stack([X[t] for t in tids])
    err, z = reproj_errors(P, K, Xa, obs[fr][:, tids])
    m = np.isfinite(obs[fr][:, tids, 0])
    bad = np.where(m, (err > thr) | (z <= 0), False).any(0)
    return {int(t): X[int(t)] for t in tids[~bad]}
