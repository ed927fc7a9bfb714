"""VGGT (Visual Geometry Grounded Transformer): depth, intrinsics and poses from RGB alone.

Input mapping (upstream ``load_and_preprocess_images(mode="crop")``, reproduced on arrays):
the frame is resized with PIL bicubic to width 518 and height ``round(H * 518 / W / 14) * 14``; when
that height exceeds 518 the middle 518 rows are kept (centre crop, offset ``top``). With TraceForge's
pixel-centre convention a video pixel ``x`` maps to ``x' = (x + 0.5) * sx - 0.5`` (``sx = 518 / W``)
and ``y' = (y + 0.5) * sy - 0.5 - top`` (``sy = new_h / H``; sx and sy differ slightly because of
the rounding to 14), i.e. ``K_518 = A @ K_video`` and ``K_video = A^-1 @ K_518``. Depth is z along
the optical axis, so resizing the map changes where it is sampled, never its values; it is resized
back to the video with ``cv2.resize`` (bilinear, same pixel-centre mapping); cropped-away rows have
no depth (0).

Outputs: upstream ``pose_enc`` (absT_quaR_FoV: translation, quaternion x y z w, fov_h, fov_w) decodes
to ``extrinsic`` (camera-from-world, OpenCV axes, world = the window's first frame) and ``intrinsic``
in the 518 image's pixels; the decode is
reimplemented here exactly as ``vggt.utils.pose_enc.pose_encoding_to_extri_intri`` so the upstream
package is needed only to build the network. VGGT predicts only the field of view; upstream puts the
principal point at ``(w/2, h/2)`` of an integer-centred grid (half a pixel off centre), the adapter
puts it at the image centre ``((w-1)/2, (h-1)/2)``. Depth with ``depth_conf`` below ``conf_threshold`` is
invalid (0).

Long chunks run in windows of ``window`` frames overlapping by ``overlap``; each window is joined to
the frames before it by a similarity (Umeyama) fitted on the overlap frames' camera centres and
depth points, so poses and depth share the first window's scale. VGGT's scale is arbitrary: with
sensor depth in the clip the prediction is aligned to it (TraceGen: per-pixel sensor/predicted ratio,
Gaussian-smoothed by normalized convolution so holes fill; one global median ratio where the sensor
depth is sparse; translations scaled by the global median) and the scale is "metric", otherwise
"relative".
"""

from __future__ import annotations

import logging

import cv2
import numpy as np

from .. import geometry as geo
from ..config import Config
from ..learned import LearnedConfig, MissingWeights, ModelSlot, autocast, choose_dtype, load_state, weights_problem
from ..registry import CAMERAS
from ..types import Cameras, Clip, SourceInfo, Tracks

log = logging.getLogger(__name__)

VGGT_WIDTH = 518
PATCH = 14
ENV_WEIGHTS = "TRACEFORGE_VGGT_WEIGHTS"
SPARSE_SENSOR_FRAC = 0.05  # below this fraction of valid sensor pixels a frame uses the global ratio

__all__ = ["VGGTBackend", "MissingWeights", "resize_geometry", "preprocess", "decode_pose_encoding",
           "encode_pose", "metric_align", "plan_windows"]


# --------------------------------------------------------------------------------------------- input
def resize_geometry(width: int, height: int) -> dict:
    """Sizes and the video -> model pixel map ``A`` (3x3) of upstream's "crop" preprocessing."""
    new_w = VGGT_WIDTH
    new_h = round(height * (new_w / width) / PATCH) * PATCH
    top = (new_h - VGGT_WIDTH) // 2 if new_h > VGGT_WIDTH else 0
    out_h = min(new_h, VGGT_WIDTH)
    sx, sy = new_w / width, new_h / height
    A = np.array([[sx, 0.0, 0.5 * sx - 0.5], [0.0, sy, 0.5 * sy - 0.5 - top], [0.0, 0.0, 1.0]])
    return {"new_w": new_w, "new_h": new_h, "top": top, "out_w": new_w, "out_h": out_h, "A": A}


def preprocess(frames: np.ndarray) -> np.ndarray:
    """(T, H, W, 3) uint8 -> (T, 3, h, w) float32 in [0, 1], as ``load_and_preprocess_images``."""
    from PIL import Image

    T, H, W = frames.shape[:3]
    g = resize_geometry(W, H)
    out = np.empty((T, 3, g["out_h"], g["out_w"]), np.float32)
    for i, f in enumerate(frames):
        img = np.asarray(Image.fromarray(f).resize((g["new_w"], g["new_h"]), Image.Resampling.BICUBIC))
        img = img[g["top"]:g["top"] + g["out_h"]]
        out[i] = img.transpose(2, 0, 1).astype(np.float32) / 255.0
    return out


def to_video(maps: np.ndarray, width: int, height: int, fill: float = 0.0) -> np.ndarray:
    """Model-resolution maps (n, h, w) -> video resolution (n, H, W), bilinear; rows cropped away by the
    preprocessing (and pixels next to them) get ``fill``."""
    g = resize_geometry(width, height)
    out = np.empty((len(maps), height, width), np.float32)
    for i, m in enumerate(maps):
        m = m.astype(np.float32)
        if g["new_h"] != g["out_h"]:
            full = np.full((g["new_h"], g["new_w"]), np.nan, np.float32)
            full[g["top"]:g["top"] + g["out_h"]] = m
            m = full
        r = cv2.resize(m, (width, height), interpolation=cv2.INTER_LINEAR)
        out[i] = np.where(np.isfinite(r), r, fill)
    return out


# ------------------------------------------------------------------------------------ pose encoding
def decode_pose_encoding(pose_enc: np.ndarray, image_size_hw: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    """Upstream ``pose_encoding_to_extri_intri`` ("absT_quaR_FoV") in numpy: (..., 9) ->
    extrinsic (..., 3, 4) camera-from-world, intrinsic (..., 3, 3) in pixels of an ``image_size_hw`` image."""
    pe = np.asarray(pose_enc, np.float64)
    T, quat, fov_h, fov_w = pe[..., :3], pe[..., 3:7], pe[..., 7], pe[..., 8]
    ext = np.concatenate([geo.quat_to_matrix(quat), T[..., None]], -1)
    H, W = image_size_hw
    K = np.zeros(pe.shape[:-1] + (3, 3))
    K[..., 0, 0] = (W / 2.0) / np.tan(fov_w / 2.0)
    K[..., 1, 1] = (H / 2.0) / np.tan(fov_h / 2.0)
    K[..., 0, 2] = W / 2
    K[..., 1, 2] = H / 2
    K[..., 2, 2] = 1.0
    return ext, K


def encode_pose(extrinsic: np.ndarray, intrinsic: np.ndarray, image_size_hw: tuple[int, int]) -> np.ndarray:
    """Upstream ``extri_intri_to_pose_encoding`` ("absT_quaR_FoV"): the inverse of :func:`decode_pose_encoding`."""
    H, W = image_size_hw
    fov_h = 2 * np.arctan((H / 2) / intrinsic[..., 1, 1])
    fov_w = 2 * np.arctan((W / 2) / intrinsic[..., 0, 0])
    return np.concatenate([extrinsic[..., :3, 3], geo.matrix_to_quat(extrinsic[..., :3, :3]),
                           fov_h[..., None], fov_w[..., None]], -1).astype(np.float32)


# ----------------------------------------------------------------------------------------- windows
def plan_windows(T: int, window: int, overlap: int) -> list[tuple[int, int]]:
    """Half-open frame ranges covering ``[0, T)``; consecutive ranges share at least ``overlap`` frames
    and the last one is full length (it starts earlier rather than being short)."""
    if T <= window:
        return [(0, T)]
    out = [(0, window)]
    while out[-1][1] < T:
        s = min(out[-1][1] - overlap, T - window)
        out.append((s, min(s + window, T)))
    return out


def _to44(ext: np.ndarray) -> np.ndarray:
    out = np.zeros(ext.shape[:-2] + (4, 4))
    out[..., :3, :] = ext
    out[..., 3, 3] = 1.0
    return out


def _overlap_points(poses_a, depth_a, K_a, poses_b, depth_b, K_b, step: int):
    """Corresponding 3D points of the same frames in two reconstructions: camera centres, plus depth
    pixels valid in both (every ``step`` pixels), each in its reconstruction's world frame."""
    src, dst = [geo.camera_centres(poses_b)], [geo.camera_centres(poses_a)]
    H, W = depth_a.shape[1:]
    vv, uu = np.mgrid[step // 2:H:step, step // 2:W:step]
    uv = np.stack([uu.ravel(), vv.ravel()], -1).astype(np.float64)
    for i in range(len(poses_a)):
        za = depth_a[i][vv.ravel(), uu.ravel()].astype(np.float64)
        zb = depth_b[i][vv.ravel(), uu.ravel()].astype(np.float64)
        m = (za > 0) & (zb > 0) & np.isfinite(za) & np.isfinite(zb)
        if not m.any():
            continue
        dst.append(geo.transform(geo.invert(poses_a[i]), geo.lift(uv[m], za[m], K_a[i])))
        src.append(geo.transform(geo.invert(poses_b[i]), geo.lift(uv[m], zb[m], K_b[i])))
    return np.concatenate(src), np.concatenate(dst)


def _apply_similarity(s: float, R: np.ndarray, t: np.ndarray, cam_from_w: np.ndarray) -> np.ndarray:
    """``cam_from_ref`` (in ref units) of cameras given in a frame w with ``p_ref = s R p_w + t``."""
    Ri, ti = cam_from_w[..., :3, :3], cam_from_w[..., :3, 3]
    out = np.zeros_like(cam_from_w)
    out[..., :3, :3] = Ri @ R.T
    out[..., :3, 3] = s * ti - np.einsum("...ij,j->...i", Ri @ R.T, t)
    out[..., 3, 3] = 1.0
    return out


# ------------------------------------------------------------------------------------------ metric
def metric_align(pred: np.ndarray, sensor: np.ndarray, sigma_px: float, zmin: float = 1e-6,
                 zmax: float = np.inf, sparse_frac: float = SPARSE_SENSOR_FRAC) -> tuple[np.ndarray, float, dict]:
    """Scale predicted depth (T, H, W) to the sensor's metres (TraceGen's alignment).

    Per pixel ``r = sensor / pred`` where both are valid; per frame a scale map
    ``G*(r m) / G*(m)`` (Gaussian ``sigma_px``, normalized convolution, so holes in the sensor depth are
    filled from their neighbourhood); a frame whose valid fraction is below ``sparse_frac``, and pixels
    too far from any valid one, use the global median ratio. Returns (aligned depth, global median
    ratio, stats). Invalid predicted depth stays 0.
    """
    pv = np.isfinite(pred) & (pred > 0)
    sv = np.isfinite(sensor) & (sensor >= zmin) & (sensor <= zmax)
    both = pv & sv
    if not both.any():
        raise ValueError("no pixel has both sensor and predicted depth")
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = np.where(both, sensor / np.where(pv, pred, 1.0), 0.0).astype(np.float32)
    s_glob = float(np.median(ratio[both]))
    out = np.zeros_like(pred, dtype=np.float32)
    n_sparse = 0
    for t in range(len(pred)):
        m = both[t].astype(np.float32)
        if m.mean() < sparse_frac:
            scale = np.full(m.shape, s_glob, np.float32)
            n_sparse += 1
        else:
            num = cv2.GaussianBlur(ratio[t] * m, (0, 0), sigma_px, borderType=cv2.BORDER_REPLICATE)
            den = cv2.GaussianBlur(m, (0, 0), sigma_px, borderType=cv2.BORDER_REPLICATE)
            with np.errstate(divide="ignore", invalid="ignore"):
                scale = np.where(den > 1e-3, num / den, s_glob).astype(np.float32)
        out[t] = np.where(pv[t], pred[t] * scale, 0.0)
    return out, s_glob, {"metric_scale_median": s_glob, "metric_sensor_fill": float(sv.mean()),
                         "metric_sparse_frames": n_sparse}


# ----------------------------------------------------------------------------------------- backend
def load_vggt(path, device: str):
    """The upstream network with a local checkpoint (never downloads)."""
    from vggt.models.vggt import VGGT

    model = VGGT()
    model.load_state_dict(load_state(path))
    return model.eval().to(device)


@CAMERAS.register("vggt", requires=("torch", "vggt"), auto_priority=20,
                  setting=f"{ENV_WEIGHTS} (or learned.vggt_weights) to a local checkpoint file")
class VGGTBackend:
    """VGGT: depth, intrinsics and poses from RGB (relative scale; metric when the clip has depth)."""

    def __init__(self, cfg: Config, model=None, learned: LearnedConfig | None = None):
        """``model``: an object with the upstream call signature, used instead of loading weights
        (tests inject a stand-in). Nothing is loaded or downloaded here."""
        self.cfg = cfg
        self.learned = learned or LearnedConfig.from_env(base=cfg.learned)
        self._slot = ModelSlot("vggt", "VGGT", ENV_WEIGHTS, self.learned.vggt_weights, self.learned.device,
                               load_vggt, model)

    @classmethod
    def unsuitable(cls, info: SourceInfo, cfg: Config) -> str | None:
        return weights_problem(LearnedConfig.from_env(base=cfg.learned).vggt_weights, ENV_WEIGHTS, "VGGT")

    def device(self) -> str:
        return self._slot.device()

    def model(self):
        return self._slot.get()

    def run_window(self, frames: np.ndarray) -> dict:
        """One forward pass over (n, H, W, 3) frames -> extrinsic (n, 4, 4), K_518 (n, 3, 3), depth and
        conf (n, h, w) at model resolution."""
        import torch

        model = self.model()
        dev = self.device()
        dtype = choose_dtype(dev, self.learned.dtype)
        images = torch.from_numpy(preprocess(frames)).to(dev)
        with torch.no_grad(), autocast(dev, dtype):
            pred = model(images)
        h, w = images.shape[-2:]
        pose_enc = pred["pose_enc"].float().cpu().numpy()[0]
        ext, K = decode_pose_encoding(pose_enc, (h, w))
        # VGGT predicts only the field of view; upstream places the principal point at (w/2, h/2) on
        # an integer-centred pixel grid, half a pixel off the image centre. Take the image centre in
        # TraceForge's convention, which maps exactly to the video's centre ((W-1)/2, (H-1)/2).
        K[:, 0, 2], K[:, 1, 2] = (w - 1) / 2, (h - 1) / 2
        depth = pred["depth"].float().cpu().numpy()[0, ..., 0]
        conf = pred["depth_conf"].float().cpu().numpy()[0]
        return {"cam_from_w": _to44(ext), "K": K, "depth": depth, "conf": conf}

    def estimate(self, clip: Clip, tracks: Tracks, K: np.ndarray | None) -> Cameras:
        lc = self.learned
        T = clip.frames.shape[0]
        W, H = clip.size
        A_inv = np.linalg.inv(resize_geometry(W, H)["A"])
        base = dict(depth_source="vggt", pose_source="vggt")
        wins = plan_windows(T, lc.window, lc.overlap)
        poses = np.full((T, 4, 4), np.nan)
        depth = np.zeros((T, H, W), np.float32)
        Ks = np.zeros((T, 3, 3))
        quality: dict = {"vggt_windows": len(wins)}
        conf_frac = []
        fit_res = []
        done = 0
        for s, e in wins:
            out = self.run_window(clip.frames[s:e])
            d = to_video(out["depth"], W, H)
            c = to_video(out["conf"], W, H)
            d[~(c >= lc.conf_threshold)] = 0.0
            conf_frac.append(float((d > 0).mean()))
            Kv = A_inv @ out["K"]
            cw = out["cam_from_w"] @ geo.invert(out["cam_from_w"][0])  # window world = its first frame
            if s == 0:
                poses[s:e], depth[s:e], Ks[s:e] = cw, d, Kv
                done = e
                continue
            o = slice(s, done)
            src, dst = _overlap_points(poses[o], depth[o], Ks[o], cw[: done - s], d[: done - s], Kv[: done - s],
                                       step=max(4, min(W, H) // 40))
            sc, R, t = geo.umeyama(src, dst)
            res = np.linalg.norm(sc * src @ R.T + t - dst, axis=1)
            fit_res.append(float(np.median(res)))
            new = slice(done - s, e - s)
            poses[done:e] = _apply_similarity(sc, R, t, cw[new])
            depth[done:e] = d[new] * sc
            Ks[done:e] = Kv[new]
            done = e
        poses[0] = np.eye(4)
        Kc = np.median(Ks, axis=0)
        quality["vggt_conf_valid_frac"] = float(np.mean(conf_frac))
        if fit_res:
            quality["vggt_join_residual_median"] = float(np.max(fit_res))
        scale = "relative"
        if clip.depth is not None and np.isfinite(clip.depth).any() and (clip.depth > 0).any():
            c = self.cfg.camera
            try:
                depth, s_glob, st = metric_align(depth, clip.depth, lc.metric_sigma_px, c.depth_min, c.depth_max)
            except ValueError as err:
                log.warning("metric alignment failed: %s", err)
            else:
                poses[:, :3, 3] *= s_glob
                quality.update(st)
                scale = "metric"
                base["depth_source"] = "vggt+sensor-scale"
        if not (depth[0] > 0).any():
            return Cameras(ok=False, K=Kc, scale=scale, quality=quality,
                           reason="VGGT gave no confident depth in the reference frame", **base)
        return Cameras(ok=True, K=Kc, cam_from_ref=poses, depth=depth, scale=scale, quality=quality, **base)
