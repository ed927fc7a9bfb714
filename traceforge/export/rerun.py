"""Export one output folder ``OUT/<video_id>`` to a Rerun recording (``.rrd``, ``rerun-sdk``).

Every triplet that the filters keep gets its own entity subtree (``<key>`` = the triplet key)::

    /                                   ViewCoordinates RDF (static): OpenCV axes, x right, y down, z forward
    /chunk_<k:04d>/<key>/camera         Pinhole: K and [W, H] (static; when K is known)
    /chunk_<k:04d>/<key>/camera/image   EncodedImage: the stored rgb.jpg, unchanged (at the reference frame)
    /chunk_<k:04d>/<key>/camera/depth   DepthImage: depth.png in millimetres, meter = 1000 (when it exists)
    /chunk_<k:04d>/<key>/camera/image/tracks  Points2D: raw.npz uv of the visible points, one row per source frame
    /chunk_<k:04d>/<key>/trace          LineStrips3D: per point, the strips of its valid steps 0..i (3D only)
    /chunk_<k:04d>/<key>/trace/head     Points3D: each point's position at step i (3D only)

Each triplet lives in its own reference camera (chunks and triplets are not registered to each other),
so each subtree's space is that camera and the camera sits at its origin with no transform.

Timelines: ``time`` (a duration, seconds of the source: frame n at ``n / fps``) on everything that is
not static; ``frame`` (sequence, the source frame index) on the image, depth and tracks; ``step``
(sequence, the retimed step i) on the trace, which is logged at ``time = (f + retime.t[i]) / fps``
(:func:`traceforge.export.foxglove.step_times_ns`), so the trace grows as the source plays.
"""

from __future__ import annotations

import logging
from pathlib import Path

import cv2
import numpy as np

from ..preview import trace_xyz
from ..rawfile import read_raw
from .filters import Filters, iter_triplets
from .foxglove import _turbo_rgba, step_times_ns

log = logging.getLogger(__name__)


def entity(t) -> str:
    return f"/chunk_{t.meta['chunk']:04d}/{t.key}"


def _strips(xyz: np.ndarray, ok: np.ndarray, i: int) -> tuple[list[np.ndarray], list[int]]:
    """The runs (>= 2 steps) of valid steps 0..i of every point, and each run's point index."""
    strips, owner = [], []
    for k in range(xyz.shape[0]):
        idx = np.flatnonzero(ok[k, : i + 1])
        for r in np.split(idx, np.flatnonzero(np.diff(idx) != 1) + 1) if idx.size >= 2 else []:
            if r.size >= 2:
                strips.append(xyz[k, r].astype(np.float32))
                owner.append(k)
    return strips, owner


def _log_trace(rec, rr, t, path: str) -> int:
    from ..preview import depth_range

    xyz = trace_xyz(np.load(t.path("trace.npy")), np.load(t.path("valid.npy")), t.meta["K"])
    ok = np.all(np.isfinite(xyz), -1)
    if not ok.any():
        return 0
    lo, hi = depth_range(xyz[..., 2][ok])
    first = np.argmax(ok, 1)  # each point's colour: turbo on the Z of its first valid step
    colors = (_turbo_rgba(xyz[np.arange(len(xyz)), first, 2], lo, hi) * 255).astype(np.uint8)
    times = step_times_ns(t.meta, xyz.shape[1])
    for i, ns in enumerate(times):
        rec.reset_time()
        rec.set_time("time", duration=np.timedelta64(ns, "ns"))
        rec.set_time("step", sequence=i)
        strips, owner = _strips(xyz, ok, i)
        rec.log(f"{path}/trace", rr.LineStrips3D(strips, colors=colors[owner] if owner else None, radii=0.002))
        head = ok[:, i]
        rec.log(f"{path}/trace/head", rr.Points3D(xyz[head, i], colors=colors[head], radii=0.004))
    return len(times)


def _log_tracks(rec, rr, t, path: str) -> int:
    raw = read_raw(t.folder, t.key, t.meta)
    fps = float(t.meta["fps"])
    for frame, uv, vis in zip(raw["frames"], raw["uv"], raw["vis"]):
        rec.reset_time()
        rec.set_time("time", duration=float(frame) / fps)
        rec.set_time("frame", sequence=int(frame))
        rec.log(f"{path}/camera/image/tracks", rr.Points2D(uv[vis], radii=2.0))
    return len(raw["frames"])


def export_rerun(folder: Path | str, out: Path | str, filters: Filters | None = None) -> dict:
    """Write ``out`` (.rrd) from ``folder`` (``OUT/<video_id>``); returns counts of what was logged."""
    import rerun as rr

    folder, out = Path(folder), Path(out)
    triplets = list(iter_triplets(folder, filters, stats=False))
    if not triplets:
        raise ValueError(f"{folder}: no triplet to export (not a done output, or the filters kept none)")
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(f".{out.name}.tmp")
    counts = {"triplets": 0, "trace_steps": 0, "track_frames": 0, "depth_images": 0}
    with rr.RecordingStream("traceforge", recording_id=folder.name, send_properties=False) as rec:
        rec.save(tmp)
        rec.log("/", rr.ViewCoordinates.RDF, static=True)
        for t in triplets:
            path, fps, (W, H) = entity(t), float(t.meta["fps"]), t.meta["image_size"]
            if t.meta.get("K") is not None:
                rec.log(f"{path}/camera", rr.Pinhole(image_from_camera=np.asarray(t.meta["K"]), resolution=[W, H]),
                        static=True)
            rec.reset_time()
            rec.set_time("time", duration=t.meta["ref_frame"] / fps)
            rec.set_time("frame", sequence=int(t.meta["ref_frame"]))
            rec.log(f"{path}/camera/image", rr.EncodedImage(contents=t.path("rgb.jpg").read_bytes(),
                                                           media_type="image/jpeg"))
            if t.path("depth.png").exists():
                rec.log(f"{path}/camera/depth",
                        rr.DepthImage(cv2.imread(str(t.path("depth.png")), cv2.IMREAD_UNCHANGED), meter=1000.0))
                counts["depth_images"] += 1
            counts["track_frames"] += _log_tracks(rec, rr, t, path)
            if t.mode == "3d" and t.meta.get("K") is not None:
                counts["trace_steps"] += _log_trace(rec, rr, t, path)
            counts["triplets"] += 1
    tmp.replace(out)
    log.info("rerun export %s: %s", out, counts)
    return counts
