"""The storage contract (v3, :mod:`traceforge.schema`): one folder per input, ``key.field.ext`` files
per triplet (a chunk's raw arrays once, in its first triplet's ``chunk_raw.npz``), manifest last.

A video is written into a staging folder ``OUT/.partial/<video_id>.<token>/``; when every chunk and
finally ``manifest.json`` are in it, the folder is renamed to ``OUT/<video_id>``. A folder with a
manifest is complete; a killed run leaves only a staging folder, which the next run removes.
"""

from __future__ import annotations

import io
import json
import os
import shutil
import uuid
from pathlib import Path
from typing import Any, Callable

import cv2
import numpy as np

from .rawfile import CHUNK_RAW, npz_bytes, pack_chunk
from .schema import CONTRACT_VERSION, MANIFEST, MAX_ID_LEN, ChunkEntry, Manifest, TripletEntry, TripletMeta, sanitize_id, \
    triplet_key
from .types import SourceInfo, TripletResult

PARTIAL = ".partial"
__all__ = ["PARTIAL", "VideoWriter", "assign_ids", "clean_partials"]


def assign_ids(paths: list[Path]) -> dict[Path, str]:
    """Stable, unique ids for inputs (in the given order); collisions get ``_2``, ``_3``..."""
    seen: dict[str, int] = {}
    out = {}
    for p in paths:
        base = sanitize_id(p.stem if p.is_file() or p.suffix else p.name)
        n = seen.get(base, 0) + 1
        seen[base] = n
        suffix = "" if n == 1 else f"_{n}"
        out[p] = base[: MAX_ID_LEN - len(suffix)] + suffix  # still within the one id rule's length
    return out


def atomic_write_bytes(path: Path, data: bytes) -> None:
    tmp = path.with_name(f".{path.name}.{uuid.uuid4().hex[:8]}.tmp")
    with open(tmp, "wb") as f:
        f.write(data)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def atomic_write_json(path: Path, obj: Any) -> None:
    atomic_write_bytes(path, (json.dumps(obj, indent=2, default=_json_default) + "\n").encode())


def _json_default(o: Any) -> Any:
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, (np.floating, np.integer, np.bool_)):
        return o.item()
    if isinstance(o, Path):
        return str(o)
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")


def jpeg_bytes(rgb: np.ndarray, quality: int = 95, max_side: int = 0) -> bytes:
    """JPEG of an RGB image, shrunk first so its long side is at most ``max_side`` (0: as is)."""
    h, w = rgb.shape[:2]
    if max_side and max(h, w) > max_side:
        s = max_side / max(h, w)
        rgb = cv2.resize(rgb, (max(1, round(w * s)), max(1, round(h * s))), interpolation=cv2.INTER_AREA)
    # Optimised Huffman tables: the same DCT coefficients, so the same decoded pixels, in 10% fewer
    # bytes (720p, quality 95: 290 against 321 KB, 14 against 4 ms). Progressive scans saved 3% more
    # (281 KB) but took 40 ms a frame: 2 s of 03_blocks.mp4's 62 triplets.
    ok, buf = cv2.imencode(".jpg", cv2.cvtColor(np.ascontiguousarray(rgb), cv2.COLOR_RGB2BGR),
                           [cv2.IMWRITE_JPEG_QUALITY, int(quality), cv2.IMWRITE_JPEG_OPTIMIZE, 1])
    if not ok:
        raise ValueError("JPEG encoding failed")
    return buf.tobytes()


def encode_depth_mm(depth_m: np.ndarray) -> np.ndarray:
    """Metres -> uint16 millimetres; unknown -> 0; beyond 65.535 m clipped, never wrapped."""
    mm = np.where(np.isfinite(depth_m) & (depth_m > 0), np.rint(depth_m * 1000.0), 0)
    return np.clip(mm, 0, 65535).astype(np.uint16)


def _npy_bytes(arr: np.ndarray) -> bytes:
    b = io.BytesIO()
    np.save(b, arr)
    return b.getvalue()


class VideoWriter:
    """Writes one input's folder atomically (see module docstring)."""

    def __init__(self, out_root: Path, video_id: str, jpeg_quality: int = 95):
        self.out_root = Path(out_root)
        self.video_id = video_id
        self.final = self.out_root / video_id
        self.stage = self.out_root / PARTIAL / f"{video_id}.{uuid.uuid4().hex[:8]}"
        self.stage.mkdir(parents=True, exist_ok=True)
        self.jpeg_quality = jpeg_quality
        self.chunks: list[dict] = []
        self.triplets: list[dict] = []

    def write_file(self, name: str, data: bytes) -> None:
        atomic_write_bytes(self.stage / name, data)

    def write_triplet(self, k: int, r: TripletResult, raw: dict | None = None) -> str:
        """One triplet's files, its JSON validated through :class:`~traceforge.schema.TripletMeta`.
        ``raw``: where its raw arrays are in its chunk's file (:meth:`write_chunk`); without it, they
        go to a chunk file of this triplet alone."""
        key = triplet_key(self.video_id, k, r.ref_frame)
        if raw is None:
            raw = self.write_raw([key], [r])[0]
        meta = json.loads(json.dumps(dict(r.meta, chunk=k, contract=CONTRACT_VERSION, raw=raw), default=_json_default))
        meta = TripletMeta.model_validate(meta).model_dump(mode="json")
        self.write_file(f"{key}.rgb.jpg", jpeg_bytes(r.ref_rgb, self.jpeg_quality))
        if r.ref_depth is not None:
            ok, png = cv2.imencode(".png", encode_depth_mm(r.ref_depth))
            self.write_file(f"{key}.depth.png", png.tobytes())
        self.write_file(f"{key}.trace.npy", _npy_bytes(r.trace.astype(np.float32)))
        self.write_file(f"{key}.valid.npy", _npy_bytes(r.valid.astype(bool)))
        self.write_file(f"{key}.json", (json.dumps(meta, indent=2) + "\n").encode())
        entry = TripletEntry(key=key, chunk=k, ref_frame=meta["ref_frame"], frames=meta["frames"], mode=r.mode,
                             reason=meta.get("reason"))
        self.triplets.append(entry.model_dump())
        if not self.chunks or self.chunks[-1]["chunk"] != k:
            self.chunks.append(ChunkEntry(chunk=k, frames=meta["chunk_frames"], mode=r.mode, reason=entry.reason,
                                          triplets=[]).model_dump())
        self.chunks[-1]["triplets"].append(key)
        return key

    def write_raw(self, keys: list[str], results: list[TripletResult]) -> list[dict]:
        """The triplets' raw arrays as one ``<keys[0]>.chunk_raw.npz`` (:mod:`traceforge.rawfile`);
        returns each triplet's ``raw`` location."""
        data, locs = pack_chunk([r.raw for r in results])
        name = f"{keys[0]}.{CHUNK_RAW}"
        self.write_file(name, npz_bytes(data))
        return [dict(loc, file=name) for loc in locs]

    def write_chunk_file(self, k: int, name: str, data: bytes) -> None:
        """A chunk-level extra (``start.jpg``, ``preview.gif``...): a field of the chunk's first triplet."""
        chunk = next(c for c in self.chunks if c["chunk"] == k)
        self.write_file(f"{chunk['triplets'][0]}.{name}", data)

    def write_chunk(self, k: int, results: list[TripletResult], frames3: dict[str, tuple[int, np.ndarray]],
                    extras: dict[str, bytes] | None = None) -> None:
        """Chunk k's triplets, then its extras: the start/mid/end frames as JPEG, then ``extras``
        (``{"preview.gif": bytes, ...}``, rendered by :func:`traceforge.preview.preview_files`)."""
        keys = [triplet_key(self.video_id, k, r.ref_frame) for r in results]
        for r, raw in zip(results, self.write_raw(keys, results)):
            self.write_triplet(k, r, raw)
        for name, (_, rgb) in frames3.items():
            self.write_chunk_file(k, f"{name}.jpg", jpeg_bytes(rgb, self.jpeg_quality))
        for name, data in (extras or {}).items():
            self.write_chunk_file(k, name, data)

    def publish_video(self, info: SourceInfo, source: str, reason: str | None, chunking: dict[str, Any],
                      timings_s: dict[str, float], wall_s: float, config: dict[str, Any],
                      names_only: bool = False) -> dict:
        """The manifest of a processed input (what it was, how it was chunked, stage timings, the
        saved config), published with :meth:`publish`. ``names_only``: the source's paths (its
        sidecar's) are given as bare file names (the service publishes no server path)."""
        from .config import VERSION

        return self.publish({
            "video_id": self.video_id, "source": source, "status": "done", "reason": reason,
            "kind": info.kind, "fps": info.fps, "image_size": [info.width, info.height],
            "chunking": chunking,
            "timings_s": {k: round(v, 4) for k, v in timings_s.items()},
            "wall_s": round(wall_s, 3),
            "source_extra": _source_extra(info, names_only),
            "config": config, "version": VERSION,
        })

    def publish(self, manifest: dict) -> dict:
        """Write the manifest last (validated through :class:`~traceforge.schema.Manifest`), then swap
        the staged folder in for any previous one.

        Returns the manifest as written (with its ``chunks`` and ``triplets`` lists and counts)."""
        n3d = sum(t["mode"] == "3d" for t in self.triplets)
        manifest = dict(manifest, n_chunks=len(self.chunks), n_triplets=len(self.triplets), n_3d=n3d,
                        n_2d=len(self.triplets) - n3d, chunks=self.chunks, triplets=self.triplets,
                        contract=CONTRACT_VERSION)
        manifest = json.loads(json.dumps(manifest, default=_json_default))
        manifest = Manifest.model_validate(manifest).model_dump(mode="json")
        atomic_write_json(self.stage / MANIFEST, manifest)
        old = None
        if self.final.exists():
            old = self.out_root / PARTIAL / f"{self.video_id}.old.{uuid.uuid4().hex[:8]}"
            os.replace(self.final, old)
        os.replace(self.stage, self.final)
        if old is not None:
            shutil.rmtree(old, ignore_errors=True)
        return manifest

    def discard(self) -> None:
        shutil.rmtree(self.stage, ignore_errors=True)


def _source_extra(info: SourceInfo, names_only: bool) -> dict[str, Any]:
    """The reader's scalar notes for the manifest; with ``names_only``, paths (the sidecar's) become
    bare file names."""
    extra = {k: v for k, v in info.extra.items() if isinstance(v, (str, int, float, bool))}
    if names_only and isinstance(extra.get("sidecar"), str):
        extra["sidecar"] = Path(extra["sidecar"]).name
    return extra


def clean_partials(out_root: Path, owns: Callable[[str], bool] | None = None) -> int:
    """Remove staging folders a killed run left behind; returns how many. ``owns(video_id)``: only
    those of the ids it accepts (a shard must not remove the live staging of a shard running beside it)."""
    d = Path(out_root) / PARTIAL
    if not d.is_dir():
        return 0
    n = 0
    for p in d.iterdir():
        if owns is not None and not owns(p.name.split(".", 1)[0]):  # "<video_id>.<token>": ids have no dot
            continue
        shutil.rmtree(p, ignore_errors=True)
        n += 1
    return n
