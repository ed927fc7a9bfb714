"""A hand-built OUT folder, written through the real storage writer, whose triplets' measures are known
exactly: the ground truth of the quality-filter tests."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from traceforge import geometry as geo
from traceforge.store import VideoWriter
from traceforge.types import Chunk, TripletResult

W, H, N, S, T = 160, 120, 400, 32, 20
K = np.array([[150.0, 0, 80], [0, 150.0, 60], [0, 0, 1]])
# (video, chunk, mode, visible fraction, conf of visible pairs, metres (3D) or pixels (2D) moved by the movers)
SPEC = [
    ("vid_a", 0, "3d", 1.00, 0.90, 0.20),   # good
    ("vid_a", 0, "3d", 0.50, 0.90, 0.20),   # half hidden
    ("vid_a", 1, "3d", 1.00, 0.40, 0.20),   # poorly held
    ("vid_a", 1, "3d", 1.00, 0.90, 0.00),   # nothing moves
    ("vid_b", 0, "2d", 1.00, 1.00, 50.0),   # 2D, moves 50 px
    ("vid_b", 0, "2d", 0.90, 0.80, 5.0),    # 2D, moves 5 px
]


def _triplet(k: int, q: int, f: int, mode: str, vis_frac: float, conf: float, move: float) -> TripletResult:
    uv0 = geo.grid_points(W, H, 20).astype(np.float64)
    z0 = np.full(N, 2.0)
    movers = np.arange(N) < 40  # the 10% that move (the measure averages the top 5%, all movers)
    trace = np.zeros((N, S, 3), np.float32)
    for s in range(S):
        a = s / (S - 1)
        uv = uv0.copy()
        z = z0.copy()
        if mode == "3d":  # the movers go straight along the camera's x: `move` metres at Z = 2
            uv[movers, 0] += a * move * K[0, 0] / 2.0
        else:
            uv[movers, 0] += a * move
            z[:] = np.nan
        trace[:, s, :2], trace[:, s, 2] = uv, z
    vis = np.ones((T, N), bool)
    n_hidden = int(round((1 - vis_frac) * T * N))
    vis.ravel()[:n_hidden] = False
    raw = {"frames": np.arange(f, f + T), "uv": np.repeat(uv0[None], T, 0).astype(np.float32), "vis": vis,
           "conf": np.where(vis, conf, 0).astype(np.float32),
           "uvz_ref": np.zeros((T, N, 3), np.float32), "cam_from_ref": np.repeat(np.eye(4)[None], T, 0)}
    chunk = Chunk(index=k, start=k * 40, end=k * 40 + 40)
    meta = {"source": "synthetic", "chunk": k, "query": q, "frames": [f, chunk.end], "ref_frame": f,
            "chunk_frames": [chunk.start, chunk.end], "fps": 20.0, "image_size": [W, H],
            "K": K.tolist() if mode == "3d" else None, "mode": mode, "scale": "metric" if mode == "3d" else None,
            "pose": {"source": "sensor"}, "tracker": "lk", "grid": [20, 20], "steps": S,
            "retime": {"mode": "spread", "steps": S, "real_steps": S, "t": list(np.linspace(0, T - 1, S))},
            "instructions": [{"style": "human", "text": "push the box"}, {"style": "imperative", "text": "push it"}],
            "quality": {"visible_frac": vis_frac, **({"depth_fill_ref": 1.0} if mode == "3d" else {})},
            "reason": None if mode == "3d" else "static camera", "version": "test"}
    rgb = np.full((H, W, 3), 90 + 20 * q, np.uint8)
    depth = np.full((H, W), 2.0) if mode == "3d" else None
    return TripletResult(chunk=chunk, query=q, ref_frame=f, mode=mode, trace=trace, valid=np.ones((N, S), bool),
                         raw=raw, ref_rgb=rgb, ref_depth=depth, K=K if mode == "3d" else None, meta=meta)


def write_known_out(out: Path) -> list[str]:
    """Write SPEC under ``out``; returns the triplet keys in SPEC order."""
    keys = []
    for vid in dict.fromkeys(v for v, *_ in SPEC):
        w = VideoWriter(out, vid)
        q_of: dict[int, int] = {}
        for v, k, mode, vf, conf, move in SPEC:
            if v != vid:
                continue
            q = q_of.get(k, 0)
            q_of[k] = q + 1
            r = _triplet(k, q, k * 40 + 10 * q, mode, vf, conf, move)
            r.meta["video_id"] = vid
            keys.append(w.write_triplet(k, r))
        w.publish({"video_id": vid, "source": "synthetic", "status": "done", "fps": 20.0, "version": "test",
                   "config": {"chunk": {"query_stride": 10}}})
    return keys
