"""Numpy ray-cast renderer of the synthetic tabletop scene, with exact ground truth.

Colour is the mean of 2x2 sub-pixel rays (anti-aliasing); depth and object ids come from the single
ray through the pixel centre, so depth is exact (never blended across an edge). Rays are cast with
camera-frame directions ``K^-1 [u, v, 1]`` (z = 1), so a hit's ray parameter is its z-depth.
See :mod:`traceforge.synthetic.scene` for the world frame and the scene layout.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import cv2
import numpy as np

from traceforge import geometry as geo

from traceforge.synthetic.scene import (
    MOVING, OCCLUDER, TEX_SIZE, TEXEL_M, Box, SceneSpec, camera_poses, face_textures, intrinsics,
    moving_box_poses, occluder_poses, scene_boxes,
)

__all__ = ["SceneSpec", "Sequence", "render", "grid_points"]

_SUB = np.array([[-0.25, -0.25], [0.25, -0.25], [-0.25, 0.25], [0.25, 0.25]])  # 2x2 colour sub-pixels


@dataclass
class Sequence:
    """A rendered clip. ``world_from_object`` (T, 4, 4) is the moving box's pose per frame,
    ``world_from_occluder`` (T, 4, 4) the pole's (None without one)."""

    rgb: np.ndarray  # (T, H, W, 3) uint8
    depth: np.ndarray  # (T, H, W) float32 metres, z-depth at pixel centres, > 0 everywhere
    K: np.ndarray  # (3, 3) float64
    cam_from_world: np.ndarray  # (T, 4, 4) float64
    object_id: np.ndarray  # (T, H, W) int16: 0 static scenery, 1 moving box, 2 occluding pole
    fps: float
    spec: SceneSpec
    world_from_object: np.ndarray | None = field(default=None, repr=False)
    world_from_occluder: np.ndarray | None = field(default=None, repr=False)

    def __post_init__(self):
        if self.world_from_object is None:
            self.world_from_object = moving_box_poses(self.spec)
        if self.world_from_occluder is None:
            self.world_from_occluder = occluder_poses(self.spec)

    def __len__(self) -> int:
        return len(self.rgb)

    def slice(self, start: int, end: int) -> "Sequence":
        """Frames ``[start, end)`` (copies) with the matching poses; ``spec`` still describes the
        whole clip, so frame 0 of the slice is frame ``start`` of ``spec``'s motion."""
        s = slice(start, end)
        occ = None if self.world_from_occluder is None else self.world_from_occluder[s].copy()
        return replace(self, rgb=self.rgb[s].copy(), depth=self.depth[s].copy(),
                       cam_from_world=self.cam_from_world[s].copy(), object_id=self.object_id[s].copy(),
                       world_from_object=self.world_from_object[s].copy(), world_from_occluder=occ)

    def _poses_at(self, t: int) -> list[tuple[Box, np.ndarray]]:
        occ = None if self.world_from_occluder is None else self.world_from_occluder[t]
        return _posed_boxes(self.world_from_object[t], occ, self.spec)

    def ground_truth_tracks(self, uv_ref: np.ndarray, ref: int = 0, end: int | None = None) -> dict:
        """Exact tracks of query pixels ``uv_ref`` (N, 2) of frame ``ref`` over frames ``ref..end-1``.

        Returns ``uv`` (T', N, 2) projections; ``vis`` (T', N) in front, inside
        ``[0, W-1] x [0, H-1]`` and not occluded (z within max(1 cm, 1 %) of the rendered depth at
        the nearest pixel); ``xyz_ref`` (T', N, 3) the point at time t in the reference camera's
        frame (m); ``moving`` (N,) on the moving box; ``object`` (N,) 0 static, 1 moving box,
        2 pole; ``cam_from_ref`` (T', 4, 4).
        """
        uv_ref = np.asarray(uv_ref, np.float64).reshape(-1, 2)
        end = len(self) if end is None else end
        ts = np.arange(ref, end)
        ref_from_world = self.cam_from_world[ref]
        world_from_ref = np.linalg.inv(ref_from_world)
        d_cam = np.linalg.inv(self.K) @ np.vstack([uv_ref.T, np.ones(len(uv_ref))])
        d = world_from_ref[:3, :3] @ d_cam
        c = world_from_ref[:3, 3]
        t, obj, _, _ = _cast(c, d, self._poses_at(ref))
        p0 = c[:, None] + t * d  # (3, N) world at time ref
        moving = obj == MOVING
        # Points on a moving object ride along with it: p(t) = world_from_obj(t) obj_from_world(ref) p0.
        p = np.repeat(p0[None], len(ts), axis=0)  # (T', 3, N)
        for b, poses in ((MOVING, self.world_from_object), (OCCLUDER, self.world_from_occluder)):
            on = obj == b
            if poses is None or not on.any():
                continue
            motion = poses[ts] @ np.linalg.inv(poses[ref])  # (T', 4, 4)
            p[:, :, on] = motion[:, :3, :3] @ p0[:, on] + motion[:, :3, 3:]
        cam = self.cam_from_world[ts, :3, :3] @ p + self.cam_from_world[ts, :3, 3:]
        z = cam[:, 2]
        front = z > 1e-6
        with np.errstate(divide="ignore", invalid="ignore"):
            uv = np.stack([self.K[0, 0] * cam[:, 0] / z + self.K[0, 2], self.K[1, 1] * cam[:, 1] / z + self.K[1, 2]], -1)
        h, w = self.depth.shape[1:]
        e = 1e-6  # a pixel on the border projects to -1e-14 with some BLAS builds: still inside
        inside = (front & (uv[..., 0] >= -e) & (uv[..., 0] <= w - 1 + e) & (uv[..., 1] >= -e)
                  & (uv[..., 1] <= h - 1 + e))
        ui = np.clip(np.rint(np.nan_to_num(uv[..., 0])), 0, w - 1).astype(np.int64)
        vi = np.clip(np.rint(np.nan_to_num(uv[..., 1])), 0, h - 1).astype(np.int64)
        d_img = self.depth[ts[:, None], vi, ui].astype(np.float64)
        vis = inside & (z <= d_img + np.maximum(0.01, 0.01 * d_img))
        xyz_ref = np.einsum("ij,tjn->tni", ref_from_world[:3, :3], p) + ref_from_world[:3, 3]
        ids = np.where(moving, 1, np.where(obj == OCCLUDER, 2, 0))
        return {"uv": uv, "vis": vis, "xyz_ref": xyz_ref, "moving": moving, "object": ids,
                "cam_from_ref": self.cam_from_world[ts] @ world_from_ref}


def grid_points(width: int, height: int, n: int = 20) -> np.ndarray:
    """(n*n, 2) float64 query pixels: the project's grid (:func:`traceforge.geometry.grid_points`)."""
    return geo.grid_points(width, height, n).astype(np.float64)


def _posed_boxes(world_from_moving: np.ndarray, world_from_occluder: np.ndarray | None = None,
                 spec: SceneSpec | None = None) -> list[tuple[Box, np.ndarray]]:
    """(box, box_from_world) for every box, the moving one (and the pole) at the given pose."""
    boxes = scene_boxes(spec)
    poses = [b.world_from_box for b in boxes]
    poses[MOVING] = world_from_moving
    if world_from_occluder is not None:
        poses[OCCLUDER] = world_from_occluder
    return [(b, np.linalg.inv(p)) for b, p in zip(boxes, poses)]


def _argext(a, b, c, pick):
    """Elementwise min/max of three arrays (``pick`` = np.minimum or np.maximum) and which one
    won (0, 1, 2). Cheaper than argmin over a leading axis, which numpy transposes."""
    better = (np.less if pick is np.minimum else np.greater)
    ab = better(b, a)
    m = np.where(ab, b, a)
    c_wins = better(c, m)
    return np.where(c_wins, c, m), np.where(c_wins, 2, ab.astype(np.int8))


def _hit_box(c, d, box: Box, box_from_world):
    """Slab test of rays ``c + t d`` (d: (3, ...)) against one box. Returns t (...) (inf on a miss),
    local face index (...) and texture coordinates (2, ...) in texels."""
    r = box_from_world[:3, :3]
    o = (r @ c + box_from_world[:3, 3]).astype(d.dtype)  # numpy scalars of another dtype would promote
    half = box.half.astype(d.dtype)
    dl = d if np.allclose(r, np.eye(3), rtol=0, atol=1e-15) else np.tensordot(r.astype(d.dtype), d, axes=1)
    t_lo, t_hi = [], []
    for k in range(3):
        dk = np.where(np.abs(dl[k]) < 1e-12, 1e-12, dl[k])  # axis-parallel: huge, finite slab params
        t_lo.append((-half[k] - o[k]) / dk)
        t_hi.append((half[k] - o[k]) / dk)
    if box.inside:  # leave through the nearest exit plane
        t, axis = _argext(*[np.maximum(a, b) for a, b in zip(t_lo, t_hi)], np.minimum)
    else:  # enter through the farthest entry plane, if that is before the nearest exit
        t, axis = _argext(*[np.minimum(a, b) for a, b in zip(t_lo, t_hi)], np.maximum)
        t_out = np.minimum(np.minimum(np.maximum(t_lo[0], t_hi[0]), np.maximum(t_lo[1], t_hi[1])),
                           np.maximum(t_lo[2], t_hi[2]))
        t = np.where((t <= t_out) & (t > 1e-9), t, np.inf)
    p = [o[k] + t * dl[k] for k in range(3)]  # local point, box centre at 0
    side = np.where(axis == 0, p[0], np.where(axis == 1, p[1], p[2])) > 0
    # In-plane axes (axis+1, axis+2) of the face, local metres -> texels (textures wrap).
    tex = np.stack([np.where(axis == 0, p[j % 3], np.where(axis == 1, p[(j + 1) % 3], p[(j + 2) % 3]))
                    for j in (1, 2)]) / TEXEL_M
    return t, 2 * axis + side, tex


def _cast(c, d, posed, windows=None):
    """Nearest hit of rays ``c + t d`` over all boxes. ``windows``: per box, an index into the
    trailing dims of ``d`` outside which that box cannot be hit (None = everywhere).
    Returns t (...), object index (...), global face (...), texture coords (2, ...)."""
    shape = d.shape[1:]
    best = np.full(shape, np.inf, d.dtype)
    obj = np.zeros(shape, np.int16)
    face = np.zeros(shape, np.int64)
    tex = np.zeros((2,) + shape, d.dtype)
    for b, (box, box_from_world) in enumerate(posed):
        win = (Ellipsis,) if windows is None or windows[b] is None else windows[b]
        if win is False:
            continue
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):  # misses are inf
            t, f, tx = _hit_box(c, d[(slice(None),) + win], box, box_from_world)
        closer = t < best[win]
        np.copyto(best[win], t, where=closer)
        np.copyto(obj[win], np.int16(b), where=closer)
        np.copyto(face[win], 6 * b + f, where=closer)
        np.copyto(tex[(slice(None),) + win], tx, where=closer[None])
    return best, obj, face, tex


def _window(box: Box, world_from_box, cam_from_world, K, w, h):
    """Pixel block (rows, cols) covering the box's projection, False if off screen, None if unknown."""
    if box.inside:
        return None
    corners = np.array(np.meshgrid([-1, 1], [-1, 1], [-1, 1])).reshape(3, -1) * box.half[:, None]
    cam = (cam_from_world @ world_from_box)[:3] @ np.vstack([corners, np.ones(8)])
    if np.any(cam[2] < 0.01):
        return None
    uv = (K @ cam)[:2] / cam[2]
    u0, v0 = np.floor(uv.min(axis=1)).astype(int) - 1
    u1, v1 = np.ceil(uv.max(axis=1)).astype(int) + 2  # margin covers the +-0.25 px sub-rays
    u0, v0, u1, v1 = max(u0, 0), max(v0, 0), min(u1, w), min(v1, h)
    if u0 >= u1 or v0 >= v1:
        return False
    return slice(v0, v1), slice(u0, u1)


_PAD = 2  # wrapped border around each atlas tile, so bilinear taps never leave their tile


def _atlas(textures: np.ndarray) -> np.ndarray:
    """(F, S, S, 3) textures -> (F * (S + 2 PAD), S + 2 PAD, 3) atlas of wrap-padded tiles."""
    p = _PAD
    tiles = np.pad(textures, ((0, 0), (p, p), (p, p), (0, 0)), mode="wrap")
    return np.ascontiguousarray(tiles.reshape(-1, tiles.shape[2], 3))


def _sample(atlas: np.ndarray, face: np.ndarray, tx: np.ndarray) -> np.ndarray:
    """Bilinear, wrapping texture lookup (cv2.remap: 1/32 texel weights, fine at 4 mm texels).
    face (A, B) global face index, tx (2, A, B) texels -> (A, B, 3) float32."""
    n = TEX_SIZE
    mx = (np.mod(tx[0], n) + _PAD).astype(np.float32)
    my = (np.mod(tx[1], n) + _PAD + face * (n + 2 * _PAD)).astype(np.float32)
    return cv2.remap(atlas, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)


def render(spec: SceneSpec) -> Sequence:
    """Render ``spec``: RGB (2x2 supersampled), exact depth, object ids, K and poses."""
    w, h, n_frames = spec.width, spec.height, spec.n_frames
    K = intrinsics(spec)
    cam_from_world = camera_poses(spec)
    world_from_moving = moving_box_poses(spec)
    world_from_occ = occluder_poses(spec)
    boxes = scene_boxes(spec)
    atlas = _atlas(face_textures(spec, boxes))
    uu, vv = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
    # Camera-frame ray directions (3, 4, H, W) of the 2x2 colour sub-rays, and (3, H, W) centres.
    pix = np.stack([uu[None] + _SUB[:, 0, None, None], vv[None] + _SUB[:, 1, None, None], np.ones((4, h, w))])
    d_sub = np.tensordot(np.linalg.inv(K), pix, axes=1)
    d_mid = np.tensordot(np.linalg.inv(K), np.stack([uu, vv, np.ones((h, w))]), axes=1)
    rgb = np.empty((n_frames, h, w, 3), np.uint8)
    depth = np.empty((n_frames, h, w), np.float32)
    object_id = np.empty((n_frames, h, w), np.int16)
    for i in range(n_frames):
        world_from_cam = np.linalg.inv(cam_from_world[i])
        c, r = world_from_cam[:3, 3], world_from_cam[:3, :3]
        posed = _posed_boxes(world_from_moving[i], None if world_from_occ is None else world_from_occ[i], spec)
        wins = [_window(b, np.linalg.inv(bfw), cam_from_world[i], K, w, h) for b, bfw in posed]
        # Depth and ids: float64 centre rays, the same computation as ground_truth_tracks.
        t, obj, _, _ = _cast(c, np.tensordot(r, d_mid, axes=1), posed, wins)
        depth[i] = t
        object_id[i] = np.where(obj == MOVING, 1, np.where(obj == OCCLUDER, 2, 0))
        # Colour: float32 is plenty and twice as fast.
        sub_wins = [w_ if w_ is None or w_ is False else (slice(None),) + w_ for w_ in wins]
        _, _, face, tx = _cast(c, np.tensordot(r, d_sub, axes=1).astype(np.float32), posed, sub_wins)
        colour = _sample(atlas, face.reshape(4 * h, w), tx.reshape(2, 4 * h, w)).reshape(4, h, w, 3)
        rgb[i] = np.clip(colour.mean(axis=0) * 255.0 + 0.5, 0, 255).astype(np.uint8)
    return Sequence(rgb=rgb, depth=depth, K=K, cam_from_world=cam_from_world, object_id=object_id,
                    fps=spec.fps, spec=spec, world_from_object=world_from_moving,
                    world_from_occluder=world_from_occ)
