"""STAND-INS for the upstream networks, computed from the synthetic scene's ground truth.

These are NOT VGGT or CoTracker3: their weights cannot be downloaded here, so the tests exercise the
adapters (input layout, resizing, pose decoding, windows, scale alignment, coordinate mapping) with
objects that have the upstream call signatures and return the upstream tensor layouts.
"""

from __future__ import annotations

import cv2
import numpy as np
import torch

from traceforge.camera.vggt import encode_pose, preprocess, resize_geometry


def _thumb(img: np.ndarray) -> np.ndarray:
    return cv2.resize(img.astype(np.float32), (32, 24), interpolation=cv2.INTER_AREA)


class _FrameMatcher:
    """Finds which frames of the sequence an input shows (the stand-ins see only pixels)."""

    def __init__(self, rgb: np.ndarray):
        self.thumbs = np.stack([_thumb(f.astype(np.float32) / 255.0) for f in rgb])

    def index(self, img_hwc01: np.ndarray) -> int:
        d = np.abs(self.thumbs - _thumb(img_hwc01)[None]).mean(axis=(1, 2, 3))
        return int(np.argmin(d))


class VGGTStandIn(torch.nn.Module):
    """Stand-in for ``vggt.models.vggt.VGGT``: ``model(images (S, 3, h, w) in [0, 1])`` -> dict with
    ``pose_enc`` (1, S, 9), ``depth`` (1, S, h, w, 1), ``depth_conf`` (1, S, h, w), ``world_points``
    (1, S, h, w, 3), ``world_points_conf``, ``images``, from ground truth.

    Like VGGT, the world is the first input frame and the scale is arbitrary: each call normalises by
    the mean depth of its first frame (times ``unit``), so windows differ in scale. ``depth_factor(x,
    W)`` multiplies the depth by a field of the video column x (a scale error to be aligned away);
    ``low_conf`` (x, y, w, h) in video pixels marks a box of low confidence.
    """

    def __init__(self, seq, unit: float = 1.0, depth_factor=None, pose_factor: float = 1.0,
                 low_conf=None, normalise: bool = True):
        super().__init__()
        self.seq = seq
        self.unit = unit
        self.depth_factor = depth_factor
        self.pose_factor = pose_factor
        self.low_conf = low_conf
        self.normalise = normalise
        self._dummy = torch.nn.Parameter(torch.zeros(1), requires_grad=False)
        self._pre_matcher = None
        self.calls = []

    def forward(self, images: torch.Tensor) -> dict:
        if images.dim() == 4:
            images = images[None]
        B, S, _, h, w = images.shape
        seq = self.seq
        H, W = seq.rgb.shape[1:3]
        g = resize_geometry(W, H)
        assert (h, w) == (g["out_h"], g["out_w"]) and h % 14 == 0 and w == 518
        # Identify the frames by comparing with the same preprocessing of the sequence.
        if self._pre_matcher is None:
            self._pre_matcher = _FrameMatcher((preprocess(seq.rgb).transpose(0, 2, 3, 1) * 255).astype(np.uint8))
        imgs = images[0].float().cpu().numpy().transpose(0, 2, 3, 1)
        idx = [self._pre_matcher.index(im) for im in imgs]
        idx = np.array(idx)
        self.calls.append(idx)
        cam_from_first = seq.cam_from_world[idx] @ np.linalg.inv(seq.cam_from_world[idx[0]])
        depth_v = seq.depth[idx].astype(np.float64)
        if self.depth_factor is not None:
            xs = np.arange(W)[None, :]
            depth_v = depth_v * self.depth_factor(xs, W)[None]
        c = self.unit / float(seq.depth[idx[0]].mean()) if self.normalise else self.unit
        cam_from_first[:, :3, 3] *= c * self.pose_factor
        # Depth sampled at the model pixels: resize the video depth with the same map as the frames.
        depth_m = np.stack([cv2.resize(d.astype(np.float32), (g["new_w"], g["new_h"]),
                                       interpolation=cv2.INTER_LINEAR)[g["top"]:g["top"] + h] for d in depth_v]) * c
        conf = np.full(depth_m.shape, 5.0, np.float32)
        if self.low_conf is not None:
            x, y, bw, bh = self.low_conf
            A = g["A"]
            x0, y0 = A[0, 0] * x + A[0, 2], A[1, 1] * y + A[1, 2]
            x1, y1 = A[0, 0] * (x + bw) + A[0, 2], A[1, 1] * (y + bh) + A[1, 2]
            conf[:, max(0, int(y0)):int(y1), max(0, int(x0)):int(x1)] = 1.01
        K518 = g["A"] @ seq.K
        pose_enc = encode_pose(cam_from_first[:, :3, :], np.repeat(K518[None], S, 0), (h, w))
        # world points as upstream's unprojection (pixel grid, decoded K with centre w/2, h/2)
        vv, uu = np.mgrid[0:h, 0:w]
        fx, fy = K518[0, 0], K518[1, 1]
        cam = np.stack([(uu - w / 2) / fx * depth_m, (vv - h / 2) / fy * depth_m, depth_m], -1)
        w_from_c = np.linalg.inv(cam_from_first)
        wp = np.einsum("sij,shwj->shwi", w_from_c[:, :3, :3], cam) + w_from_c[:, None, None, :3, 3]
        t = lambda a: torch.from_numpy(np.ascontiguousarray(a, dtype=np.float32))[None]
        return {"pose_enc": t(pose_enc), "depth": t(depth_m[..., None]), "depth_conf": t(conf),
                "world_points": t(wp), "world_points_conf": t(conf), "images": images}


class CoTrackerStandIn(torch.nn.Module):
    """Stand-in for ``cotracker.predictor.CoTrackerPredictor``: ``model(video (B, T, 3, H, W) 0..255,
    queries=(B, N, 3) [t, x, y])`` -> ``(pred_tracks (B, T, N, 2), pred_visibility (B, T, N))`` in the
    input video's pixels. It reproduces the predictor's coordinate handling: queries are scaled into
    ``interp_shape`` (384, 512) by ``(W' - 1) / (W - 1)``, the "network" (ground truth) answers there,
    the query rows are overwritten with the queries, and tracks are scaled back."""

    interp_shape = (384, 512)

    def __init__(self, seq, noise_px: float = 0.0, seed: int = 0):
        super().__init__()
        self.seq = seq
        self.noise_px = noise_px
        self.rng = np.random.default_rng(seed)
        self._dummy = torch.nn.Parameter(torch.zeros(1), requires_grad=False)
        self.matcher = _FrameMatcher(seq.rgb)

    def forward(self, video, queries=None, **kw):
        B, T, C, H, W = video.shape
        assert C == 3 and float(video.max()) > 1.5, "video must be float 0..255"
        start = self.matcher.index(video[0, 0].permute(1, 2, 0).cpu().numpy() / 255.0)
        ih, iw = self.interp_shape
        s = np.array([(iw - 1) / (W - 1), (ih - 1) / (H - 1)])
        q = queries[0].double().cpu().numpy().copy()
        q[:, 1:] *= s  # upstream: queries into the model resolution
        N = len(q)
        tracks = np.zeros((T, N, 2))
        vis = np.zeros((T, N), bool)
        for t0 in np.unique(q[:, 0]).astype(int):
            g = q[:, 0] == t0
            gt = self.seq.ground_truth_tracks(q[g, 1:] / s, ref=start + t0, end=start + T)
            tracks[t0:, g] = gt["uv"] * s  # the "network" output at the model resolution
            vis[t0:, g] = gt["vis"]
            # upstream also tracks backwards from the query frame; the stand-in marks those frames
            # visible at the query position, which a caller must discard
            tracks[:t0, g] = q[g, 1:]
            vis[:t0, g] = True
            tracks[t0, g] = q[g, 1:]
            vis[t0, g] = True
        if self.noise_px:
            tracks = tracks + self.rng.normal(0, self.noise_px, tracks.shape) * s
        tracks[q[:, 0].astype(int), np.arange(N)] = q[:, 1:]  # query rows exact, as upstream
        tracks = tracks / s  # upstream: back to the input video's pixels
        return (torch.from_numpy(tracks.astype(np.float32))[None],
                torch.from_numpy(vis)[None])
