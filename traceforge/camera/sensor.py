"""Depth from the recording; camera motion by PnP against keyframes expressed in the reference camera.

Each frame is registered to the latest keyframe's 3D points, which are already in the reference
camera's frame, so error grows only per keyframe hop, not per frame as in chained frame-to-frame
odometry, while tracks stay short enough not to drift. RANSAC rejects points on moving objects;
Levenberg-Marquardt refines on the inliers. A frame no keyframe can register (motion blur) is
registered from its depth alone (ICP against the previous frame), so the chain goes on.

When the colour camera has a rolling shutter (``camera.rolling_shutter_s``) or the depth images
carry their own time stamps (TUM), a second pass corrects both with the velocities of the first
pass's poses (:mod:`._timing`), reusing its tracks.
"""

from __future__ import annotations

import dataclasses
import logging

import cv2
import numpy as np

from .. import geometry as geo
from ..config import Config
from ..registry import CAMERAS
from ..types import Cameras, Clip, SourceInfo, Tracks
from . import _timing

log = logging.getLogger(__name__)


def valid_depth(z: np.ndarray, cfg) -> np.ndarray:
    return np.isfinite(z) & (z >= cfg.depth_min) & (z <= cfg.depth_max)


def register_to_reference(obj: np.ndarray, img: np.ndarray, K: np.ndarray, cfg) -> tuple[np.ndarray | None, dict]:
    """``cam_from_ref`` from reference-camera points ``obj`` (M, 3) seen at pixels ``img`` (M, 2)."""
    pose, inl, err = geo.pnp_refined(obj, img, K, cfg.ransac_px, cfg.min_inliers, iters=200)
    return pose, {"points": int(len(obj)), "inliers": int(len(inl)),
                  "reproj_px": None if pose is None else err}


@dataclasses.dataclass
class Motion:
    """What the timing corrections need from a previous pass (see :mod:`._timing`)."""

    w: np.ndarray  # (T, 3) angular velocity, rad/s, camera frame
    v: np.ndarray  # (T, 3) linear velocity, m/s
    depth_dt: np.ndarray  # (T,) depth time minus colour time, seconds
    readout_s: float  # rolling-shutter readout time, seconds (0 = global shutter)

    depth_readout_s: float = 0.0  # the depth camera's own rolling-shutter readout, seconds

    def depth_at(self, depth: np.ndarray, uv: np.ndarray, K: np.ndarray, t: int, H: int, c,
                 unsure: np.ndarray | None = None) -> np.ndarray:
        """Frame t's depth along the colour rays through ``uv``, each ray seen at its row's time."""
        dt = self.depth_dt[t] - _timing.row_offsets(uv[:, 1], H, self.readout_s)
        return _timing.depth_at_colour(depth, uv, K, c.depth_edge_tol, self.w[t], self.v[t], dt,
                                       self.depth_readout_s, unsure=unsure)


def lift_points(depth: np.ndarray, uv: np.ndarray, K: np.ndarray, c, motion: Motion | None, t: int
                ) -> np.ndarray:
    """Camera points (N, 3) at frame t's middle-row pose for pixels ``uv``; NaN rows where unknown."""
    H = depth.shape[0]
    if motion is None:
        z = geo.sample_depth(depth, uv, c.depth_edge_tol)
        return geo.lift(uv.astype(np.float64), z, K)
    z = motion.depth_at(depth, uv, K, t, H, c)
    p = geo.lift(uv.astype(np.float64), z, K)
    return _timing.unroll_points(p, uv[:, 1], motion.w[t], H, motion.readout_s)


def keyframe_poses(clip: Clip, K: np.ndarray, cfg: Config, anchor: Tracks | None = None,
                   motion: Motion | None = None, cache: dict | None = None) -> tuple[np.ndarray, list[dict]]:
    """``cam_from_ref`` (T, 4, 4) by PnP of each frame against the last keyframe's lifted corners.

    Fresh corners are detected in each keyframe and tracked only until the next one, so tracks stay
    short (little drift); their 3D points are the keyframe depth mapped into the reference camera
    with the keyframe's pose. A new keyframe starts every ``keyframe_every`` frames or when the
    tracked corners run low. NaN poses mark frames that could not be registered. With ``motion``
    the rolling shutter and the depth's own time are corrected; ``cache`` keeps each keyframe's
    corner tracks so a second pass does not track again.
    """
    from ..tracking.lk import LKTracker, gray_frames

    c, tc = cfg.camera, cfg.track
    T, H = clip.frames.shape[0], clip.frames.shape[1]
    cache = {} if cache is None else cache
    # Pose tracking runs at 1/2^k resolution: many short tracks matter more than sub-pixel precision.
    k = c.pose_downscale
    if "pose_pyr" not in clip.cache:
        clip.cache["pose_pyr"] = [cv2.resize(g, None, fx=0.5**k, fy=0.5**k, interpolation=cv2.INTER_AREA)
                                  for g in gray_frames(clip)] if k else gray_frames(clip)
    pyr = clip.cache["pose_pyr"]
    s = 2.0**k
    lk = LKTracker(dataclasses.replace(cfg, track=dataclasses.replace(tc, lk_window=c.pose_lk_window)))

    def observed(t, uv):  # pixels as a global-shutter camera at frame t's middle row sees them
        if motion is None:
            return uv.astype(np.float64)
        return _timing.unroll_pixels(uv, motion.w[t], K, H, motion.readout_s)

    a_obj = a_uv = a_ok = None
    if anchor is not None:
        a_obj = lift_points(clip.depth[0], anchor.uv[0], K, c, motion, 0)
        a_ok = anchor.vis & valid_depth(a_obj[:, 2], c)[None]
        a_uv = anchor.uv
    poses = np.full((T, 4, 4), np.nan)
    poses[0] = np.eye(4)
    stats: list[dict] = [{"points": 0, "inliers": 0, "reproj_px": 0.0}]
    kf = 0
    while kf < T - 1:
        end = min(T, kf + c.keyframe_every + 1)
        if (kf, end) not in cache:
            corners = cv2.goodFeaturesToTrack(pyr[kf], tc.aux_points, 0.01, tc.aux_min_distance)
            if corners is None:
                break
            uv0 = ((corners.reshape(-1, 2) + 0.5) * s - 0.5).astype(np.float32)  # low-res -> full-res pixels
            # Short tracks need no re-anchoring; RANSAC removes what the forward-backward check misses.
            uv, vis = lk.track_range(pyr, kf, end, (uv0 + 0.5) / s - 0.5, ref_refine=False)
            cache[(kf, end)] = (uv0, (uv + 0.5) * s - 0.5, vis)
        uv0, uv, vis = cache[(kf, end)]
        p = lift_points(clip.depth[kf], uv0, K, c, motion, kf)
        has = valid_depth(p[:, 2], c)
        obj = geo.transform(geo.invert(poses[kf]), p)
        nxt = kf
        for j in range(1, uv.shape[0]):
            t = kf + j
            m = vis[j] & has
            o, px = obj[m], observed(t, uv[j, m])
            if a_ok is not None:
                o = np.concatenate([o, a_obj[a_ok[t]]])
                px = np.concatenate([px, observed(t, a_uv[t, a_ok[t]])])
            pose, st = register_to_reference(o, px, K, c)
            stats.append(st)
            if pose is None or st["reproj_px"] is None or st["reproj_px"] > c.max_reproj_px:
                break
            poses[t] = pose
            nxt = t
            if st["inliers"] < c.keyframe_min_tracked:
                break
        if nxt == kf:  # the next frame failed (blur, a fast turn): register it from depth alone
            nxt = _depth_fallback(clip, kf, poses, K, c, stats)
            if nxt is None:
                break
        kf = nxt
    return poses, stats


def _depth_fallback(clip: Clip, kf: int, poses: np.ndarray, K: np.ndarray, c, stats: list[dict]) -> int | None:
    """Register frame ``kf + 1`` by point-to-plane ICP of its depth against ``kf``'s, started at
    constant angular and linear velocity. Motion blur smears colour corners but hardly the depth, so
    this carries the chain through a few blurred frames until corners track again. Returns the frame
    or None when ICP does not fit."""
    from ..depth_icp import icp_step

    t = kf + 1
    if c.depth_fallback_mm <= 0 or t >= len(poses):
        return None
    guess = np.eye(4)
    if kf > 0 and np.all(np.isfinite(poses[kf - 1])):
        tc, _ = _timing.frame_times(clip)
        step = poses[kf] @ geo.invert(poses[kf - 1])
        w = geo.rotvec(step[:3, :3]) * (tc[t] - tc[kf]) / (tc[kf] - tc[kf - 1])
        guess = geo.se3(geo.rotation_from_rotvec(w), step[:3, 3] * (tc[t] - tc[kf]) / (tc[kf] - tc[kf - 1]))
    # 10 iterations on every 4th pixel: as close to the ground truth as 20 on every 2nd (0.56 deg a step
    # on fr1_rpy) at a quarter of the time.
    t_from_kf, _, resid = icp_step(clip.depth[kf], clip.depth[t], K, init=guess, iters=10, step=4)
    ok = bool(np.isfinite(resid) and 1000 * resid <= c.depth_fallback_mm)
    stats.append({"points": 0, "inliers": 0, "reproj_px": None, "icp_mm": 1000 * resid, "icp": ok})
    if not ok:
        return None
    poses[t] = t_from_kf @ poses[kf]
    log.debug("frame %d: registered by depth ICP (%.1f mm)", t, 1000 * resid)
    return t


@CAMERAS.register("sensor", auto_priority=10)
class SensorBackend:
    """Depth from the recording (RGB-D, MCAP); poses by PnP against keyframes and the reference grid."""

    def __init__(self, cfg: Config):
        self.cfg = cfg

    @classmethod
    def unsuitable(cls, info: SourceInfo, cfg: Config) -> str | None:
        if not info.has_depth:
            return "the recording has no depth stream"
        if info.K is None:
            return "the recording has depth but no camera intrinsics (give K in a sidecar)"
        return None

    def anchor_tracks(self, clip: Clip) -> Tracks:
        """The reference grid tracked by Lucas-Kanade against its reference patch, as PnP anchors tied to
        frame 0. Their own tracking, not the pipeline's trace tracker: a tracker that keeps texture-poor
        points alive by carrying them with their neighbours (flowlk) gives positions good enough for a
        trace but not for pose (on fr1_rpy 1.10 deg against 0.60 deg; on 7-Scenes 4.7 cm against 3.7 cm).
        LK's forward-backward check drops exactly the points PnP should not use."""
        from ..tracking.lk import LKTracker

        W, H = clip.size
        return LKTracker(self.cfg).track(clip, geo.grid_points(W, H, self.cfg.track.grid))

    def estimate(self, clip: Clip, tracks: Tracks, K: np.ndarray | None) -> Cameras:
        c = self.cfg.camera
        T = clip.frames.shape[0]
        base = dict(K=K, depth_source="sensor", pose_source="sensor-pnp", scale="metric")
        if clip.depth is None or K is None:
            return Cameras(ok=False, reason="no depth or intrinsics for this chunk", **base)
        anchor = self.anchor_tracks(clip)
        poses, per_frame = keyframe_poses(clip, K, self.cfg, anchor=anchor, cache=(cache := {}))
        motion = self.motion(clip, poses)
        if motion is not None:  # a second pass with the timing corrections the first pass measured
            poses, per_frame = keyframe_poses(clip, K, self.cfg, anchor=anchor, motion=motion, cache=cache)
        good = np.all(np.isfinite(poses.reshape(T, -1)), axis=1)
        reproj = [s["reproj_px"] for s in per_frame[1:] if s["reproj_px"] is not None]
        inl_frac = [s["inliers"] / s["points"] for s in per_frame[1:] if s["points"]]
        if not per_frame[1:]:
            per_frame.append({"points": 0, "inliers": 0, "reproj_px": None})
        quality = {
            "pose_good_frames": float(good.mean()),
            "pose_reproj_px_median": float(np.median(reproj)) if reproj else None,
            "pose_inlier_frac_median": float(np.median(inl_frac)) if inl_frac else None,
            "pose_inliers_min": int(min((s["inliers"] for s in per_frame[1:] if "icp_mm" not in s), default=0)),
            "pose_depth_icp_frames": sum(bool(s.get("icp")) for s in per_frame),
        }
        if good.mean() < c.min_good_frames:
            return Cameras(
                ok=False, quality=quality,
                reason=f"camera pose unreliable in {int((~good).sum())} of {T} frames "
                f"(needs {c.min_good_frames:.0%} good; PnP inliers min {quality['pose_inliers_min']})",
                **base,
            )
        # The few frames without a reliable pose keep NaN poses: their points become invalid.
        quality["pose_failed_frames"] = int((~good).sum())
        extra = {}
        if motion is not None:
            motion = self.motion(clip, poses) or motion
            extra["row_rotvec"] = motion.w * motion.readout_s / 2
            quality["depth_dt_ms_median"] = float(1000 * np.median(np.abs(motion.depth_dt)))
        if motion is not None or c.depth_edge_margin_px > 0:
            extra["point_depth"] = self.point_depth(clip, tracks, K, motion)
        return Cameras(ok=True, cam_from_ref=poses, depth=clip.depth, quality=quality, **base, **extra)

    def motion(self, clip: Clip, poses: np.ndarray) -> Motion | None:
        """The velocities the timing corrections need, from ``poses``; None when none applies."""
        c = self.cfg.camera
        tc, td = _timing.frame_times(clip)
        dt = (td - tc) if c.depth_timing else np.zeros(len(tc))
        if c.rolling_shutter_s == 0 and c.depth_rolling_shutter_s == 0 and not np.any(dt):
            return None
        w, v = _timing.velocities(poses, tc)
        return Motion(w=w, v=v, depth_dt=dt, readout_s=c.rolling_shutter_s,
                      depth_readout_s=c.depth_rolling_shutter_s)

    def point_depth(self, clip: Clip, tracks: Tracks, K: np.ndarray, motion: Motion | None) -> np.ndarray:
        """Depth (T, N) of the grid tracks along their colour rays, read at each depth image's time;
        NaN near depth edges (``camera.depth_edge_margin_px``)."""
        c = self.cfg.camera
        z = np.full(tracks.vis.shape, np.nan)
        for t in range(len(z)):
            m = tracks.vis[t]
            unsure = (_timing.near_depth_edges(clip.depth[t], c.depth_edge_margin_px, c.depth_edge_tol)
                      if c.depth_edge_margin_px > 0 else None)
            if motion is None:
                z[t, m] = _timing.depth_at_colour(clip.depth[t], tracks.uv[t, m], K, c.depth_edge_tol,
                                                  unsure=unsure)
            else:
                z[t, m] = motion.depth_at(clip.depth[t], tracks.uv[t, m], K, t, clip.frames.shape[1], c,
                                          unsure=unsure)
        return z
