"""Previews of a chunk: the 2D tracks drawn over the chunk's frames, and the 3D trace as a picture.

Three files per chunk, beside the storage contract's files (they are extras; nothing reads them).
They show the chunk's first triplet (reference frame = the chunk's start, so its tracks and trace
cover the whole chunk) and are named by its key, so an archive groups them with that triplet; the
chunk's other triplets (later query frames) have no preview of their own:

- ``<key>.preview.mp4``: H.264 (PyAV, yuv420p) of the chunk's frames with the tracks drawn on;
- ``<key>.preview.gif``: the same, small (at most 320 px wide, at most 48 frames), for web pages;
- ``<key>.trace3d.png``: the retimed 3D trace in the reference camera, drawn as an oblique
  orthographic view with cv2 (no matplotlib needed).

Colours: 3D chunks colour each point by its depth Z in the reference frame (turbo colour map, over
the 2nd..98th percentile of the chunk's depths); 2D chunks colour by point index. Points are hidden
in frames where they are not visible, and invalid trace steps are not drawn.

The output folder holds only the reference frame, so the frames come from the caller (the pipeline
passes ``clip.frames``). :func:`preview_files` returns bytes so the pipeline writes them through its
atomic writer; :func:`write_previews` writes them next to an output stem.

av is imported inside the functions so that importing this module stays light.
"""

from __future__ import annotations

import io
from fractions import Fraction
from pathlib import Path

import cv2
import numpy as np

GIF_MAX_WIDTH = 320
GIF_MAX_FRAMES = 48
TAIL = 10  # frames of track history drawn behind each point


def _turbo(values: np.ndarray, lo: float, hi: float) -> np.ndarray:
    """(N,) values -> (N, 3) uint8 RGB with the turbo colour map; non-finite -> grey."""
    v = np.asarray(values, np.float64)
    t = np.clip((v - lo) / max(hi - lo, 1e-9), 0.0, 1.0)
    idx = np.nan_to_num(t * 255.0, nan=0.0).astype(np.uint8).reshape(-1, 1)
    rgb = cv2.applyColorMap(idx, cv2.COLORMAP_TURBO).reshape(-1, 3)[:, ::-1].copy()
    rgb[~np.isfinite(v)] = 128
    return rgb


def depth_range(z: np.ndarray) -> tuple[float, float]:
    z = np.asarray(z, np.float64)
    z = z[np.isfinite(z)]
    if z.size == 0:
        return 0.0, 1.0
    lo, hi = np.percentile(z, [2, 98])
    return float(lo), float(hi if hi > lo else lo + 1e-3)


def point_colours(raw: dict, meta: dict) -> np.ndarray:
    """(N, 3) uint8 RGB per point: turbo on reference-frame Z (3D), else by point index."""
    uvz = np.asarray(raw["uvz_ref"])
    n = uvz.shape[1]
    if meta.get("mode") == "3d":
        z = uvz[..., 2]
        zref = z[0].copy()
        # a point without depth in the reference frame: its first known depth
        for k in np.flatnonzero(~np.isfinite(zref)):
            f = z[:, k][np.isfinite(z[:, k])]
            zref[k] = f[0] if f.size else np.nan
        lo, hi = depth_range(zref)
        return _turbo(zref, lo, hi)
    return _turbo(np.arange(n, dtype=np.float64), 0, max(n - 1, 1))


def overlay_frames(frames: np.ndarray, raw: dict, meta: dict, tail: int = TAIL) -> np.ndarray:
    """(T, H, W, 3) uint8 RGB frames with each visible point and its recent track drawn on."""
    frames = np.asarray(frames)
    uv = np.asarray(raw["uv"], np.float64)
    vis = np.asarray(raw["vis"], bool)
    T = min(len(frames), len(uv))
    col = point_colours(raw, meta)
    H, W = frames.shape[1:3]
    r = max(2, int(round(min(H, W) / 120)))
    out = np.empty((T,) + frames.shape[1:], np.uint8)
    ok = vis & np.all(np.isfinite(uv), -1)
    for t in range(T):
        img = np.ascontiguousarray(frames[t, ..., :3]).astype(np.uint8).copy()
        t0 = max(0, t - tail)
        for k in np.flatnonzero(ok[t]):
            c = tuple(int(x) for x in col[k])
            prev = None
            for s in range(t0, t + 1):
                if ok[s, k]:
                    p = (int(round(uv[s, k, 0])), int(round(uv[s, k, 1])))
                    if prev is not None:
                        cv2.line(img, prev, p, c, 1, cv2.LINE_AA)
                    prev = p
                else:
                    prev = None
            cv2.circle(img, prev, r, c, -1, cv2.LINE_AA)
        out[t] = img
    return out


def encode_mp4(frames: np.ndarray, fps: float, crf: int = 23) -> bytes:
    """H.264 mp4 in memory (PyAV, yuv420p); odd sizes are cropped to even."""
    import av

    frames = np.asarray(frames)
    T, H, W = frames.shape[:3]
    H2, W2 = H - H % 2, W - W % 2
    import tempfile

    with tempfile.TemporaryDirectory(prefix="tf-preview-") as tmp:
        path = Path(tmp) / "preview.mp4"  # faststart rewrites the file, so not an in-memory buffer
        _write_mp4(path, frames[:, :H2, :W2], fps, crf, av)
        return path.read_bytes()


def _write_mp4(path: Path, frames: np.ndarray, fps: float, crf: int, av) -> None:
    H2, W2 = frames.shape[1:3]
    with av.open(str(path), "w", options={"movflags": "+faststart"}) as c:
        s = c.add_stream("libx264", rate=Fraction(float(fps) or 30.0).limit_denominator(100000))
        s.width, s.height, s.pix_fmt = W2, H2, "yuv420p"
        s.options = {"crf": str(crf), "preset": "veryfast"}
        for f in frames:
            vf = av.VideoFrame.from_ndarray(np.ascontiguousarray(f[..., :3]), "rgb24")
            for pkt in s.encode(vf):
                c.mux(pkt)
        for pkt in s.encode():
            c.mux(pkt)


def encode_gif(frames: np.ndarray, fps: float, max_width: int = GIF_MAX_WIDTH,
               max_frames: int = GIF_MAX_FRAMES) -> bytes:
    """A small looping GIF (pillow): at most ``max_width`` px wide and ``max_frames`` frames."""
    from PIL import Image

    frames = np.asarray(frames)
    T, H, W = frames.shape[:3]
    step = max(1, int(np.ceil(T / max_frames)))
    scale = min(1.0, max_width / W)
    size = (max(1, int(round(W * scale))), max(1, int(round(H * scale))))
    imgs = []
    for f in frames[::step]:
        im = Image.fromarray(np.ascontiguousarray(f[..., :3]))
        if scale < 1.0:
            im = im.resize(size, Image.BILINEAR)
        imgs.append(im.quantize(colors=64, method=Image.Quantize.FASTOCTREE))
    buf = io.BytesIO()
    ms = int(round(1000.0 * step / (float(fps) or 30.0)))
    imgs[0].save(buf, format="GIF", save_all=True, append_images=imgs[1:], duration=max(ms, 20), loop=0)
    return buf.getvalue()


def trace_xyz(trace: np.ndarray, valid: np.ndarray, K) -> np.ndarray:
    """(N, S, 3) metres in the reference camera of a 3D trace; NaN where invalid or Z unknown.

    Shared by the 3D preview and the Foxglove export (one lift of a trace)."""
    from .geometry import lift

    tr = np.asarray(trace, np.float64)
    xyz = lift(tr[..., :2], tr[..., 2], np.asarray(K, np.float64))
    xyz[~(np.asarray(valid, bool) & np.all(np.isfinite(xyz), -1))] = np.nan
    return xyz


def render_trace3d(trace: np.ndarray, valid: np.ndarray, meta: dict, ref_rgb: np.ndarray | None = None,
                   size: tuple[int, int] = (640, 480), yaw_deg: float = 35.0, pitch_deg: float = 25.0) -> np.ndarray:
    """(H, W, 3) uint8 RGB picture of the trace.

    3D chunk: an oblique orthographic view of the points (OpenCV camera axes, y down drawn down),
    each polyline coloured by Z per vertex (turbo), invalid steps hidden, step 0 marked with a dot.
    2D chunk: the u, v trace over the reference frame (or a white canvas), coloured by point index.
    """
    Wc, Hc = size
    valid = np.asarray(valid, bool)
    trace = np.asarray(trace, np.float64)
    n = trace.shape[0]
    if meta.get("mode") == "3d" and meta.get("K") is not None:
        xyz = trace_xyz(trace, valid, meta["K"])
        ok = np.all(np.isfinite(xyz), -1)
        img = np.full((Hc, Wc, 3), 255, np.uint8)
        if ok.any():
            pts = xyz[ok]
            c = np.median(pts, 0)
            a, b = np.radians(yaw_deg), np.radians(pitch_deg)
            Ry = np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])
            Rx = np.array([[1, 0, 0], [0, np.cos(b), -np.sin(b)], [0, np.sin(b), np.cos(b)]])
            R = Rx @ Ry
            q = (xyz - c) @ R.T
            qq = q[ok]
            lo, hi = np.percentile(qq[:, :2], 1, 0), np.percentile(qq[:, :2], 99, 0)
            span = float(np.max(hi - lo)) or 1.0
            s = 0.8 * min(Wc, Hc) / span
            mid = (lo + hi) / 2
            px = np.stack([(q[..., 0] - mid[0]) * s + Wc / 2, (q[..., 1] - mid[1]) * s + Hc / 2], -1)
            zlo, zhi = depth_range(xyz[..., 2][ok])
            zc = _turbo(xyz[..., 2].ravel(), zlo, zhi).reshape(n, -1, 3)
            order = np.argsort(-np.nan_to_num(q[:, 0, 2], nan=-1e9))  # far points first
            for k in order:
                idx = np.flatnonzero(ok[k])
                for i0, i1 in zip(idx[:-1], idx[1:]):
                    if i1 != i0 + 1:
                        continue
                    p0 = tuple(int(round(v)) for v in px[k, i0])
                    p1 = tuple(int(round(v)) for v in px[k, i1])
                    cv2.line(img, p0, p1, tuple(int(v) for v in zc[k, i1]), 1, cv2.LINE_AA)
                if idx.size:
                    cv2.circle(img, tuple(int(round(v)) for v in px[k, idx[0]]), 2,
                               tuple(int(v) for v in zc[k, idx[0]]), -1, cv2.LINE_AA)
            txt = f"3D trace, reference camera; colour = Z {zlo:.2f}..{zhi:.2f} m"
        else:
            txt = "3D trace: no valid point"
        cv2.putText(img, txt, (8, 18), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (0, 0, 0), 1, cv2.LINE_AA)
        return img
    W, H = meta.get("image_size") or (Wc, Hc)
    if ref_rgb is not None:
        img = np.ascontiguousarray(ref_rgb[..., :3]).astype(np.uint8).copy()
    else:
        img = np.full((int(H), int(W), 3), 255, np.uint8)
    col = _turbo(np.arange(n, dtype=np.float64), 0, max(n - 1, 1))
    ok = valid & np.all(np.isfinite(trace[..., :2]), -1)
    for k in range(n):
        idx = np.flatnonzero(ok[k])
        c = tuple(int(v) for v in col[k])
        for i0, i1 in zip(idx[:-1], idx[1:]):
            if i1 == i0 + 1:
                cv2.line(img, tuple(int(round(v)) for v in trace[k, i0, :2]),
                         tuple(int(round(v)) for v in trace[k, i1, :2]), c, 1, cv2.LINE_AA)
    cv2.putText(img, "2D trace (no depth)", (8, 18), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (255, 255, 255), 1,
                cv2.LINE_AA)
    return img


def _png(rgb: np.ndarray) -> bytes:
    ok, buf = cv2.imencode(".png", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
    if not ok:
        raise OSError("could not encode PNG")
    return buf.tobytes()


def _trace_from_raw(raw: dict) -> tuple[np.ndarray, np.ndarray]:
    uvz = np.transpose(np.asarray(raw["uvz_ref"], np.float64), (1, 0, 2))
    valid = np.all(np.isfinite(uvz[..., :2]), -1)
    return uvz, valid


def preview_files(frames: np.ndarray, raw: dict, meta: dict, trace: np.ndarray | None = None,
                  valid: np.ndarray | None = None) -> dict[str, bytes]:
    """``{"preview.mp4": ..., "preview.gif": ..., "trace3d.png": ...}``: bytes to store as
    ``<key>.<name>``. ``trace``/``valid`` are the retimed (400, 32, 3)/(400, 32) arrays; without them
    the per-frame ``raw["uvz_ref"]`` is drawn."""
    fps = float(meta.get("fps") or 30.0)
    ov = overlay_frames(frames, raw, meta)
    if trace is None or valid is None:
        trace, valid = _trace_from_raw(raw)
    ref = np.asarray(frames)[0] if len(frames) else None
    return {
        "preview.mp4": encode_mp4(ov, fps),
        "preview.gif": encode_gif(ov, fps),
        "trace3d.png": _png(render_trace3d(trace, valid, meta, ref_rgb=ref)),
    }


def write_previews(frames: np.ndarray, raw: dict, meta: dict, out_stem: Path | str,
                   trace: np.ndarray | None = None, valid: np.ndarray | None = None) -> list[Path]:
    """Write ``<out_stem>.preview.mp4``, ``.preview.gif`` and ``.trace3d.png`` atomically.

    ``out_stem`` is e.g. ``OUT/<video_id>/<key>``. When ``trace``/``valid`` are not given they are
    read from ``<out_stem>.trace.npy``/``.valid.npy`` if present."""
    from .store import atomic_write_bytes

    out_stem = Path(out_stem)
    if trace is None or valid is None:
        tp, vp = Path(f"{out_stem}.trace.npy"), Path(f"{out_stem}.valid.npy")
        if tp.exists() and vp.exists():
            trace, valid = np.load(tp), np.load(vp)
    paths = []
    for name, data in preview_files(frames, raw, meta, trace, valid).items():
        p = Path(f"{out_stem}.{name}")
        atomic_write_bytes(p, data)
        paths.append(p)
    return paths
