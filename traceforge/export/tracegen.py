"""Export ``OUT`` to the episode layout read by the public TraceGen training code
(``jayLEE0301/TraceGen``, ``dataio/datasets.py``, ``EpisodePointDataset``).

Layout (one episode per video; every triplet of the video, i.e. every query frame f of every chunk,
is one sample of that episode; ``<key>`` is the triplet key ``<video_id>-<k:04d>-<f:06d>``)::

    DIR/<video_id>/images/<key>.png            RGB reference frame (frame f)
    DIR/<video_id>/samples/<key>.npz           keypoints (400,2) f32 px, traj (400,128,3) f32 (u,v,Z),
                                               traj_2d (400,128,2) f32, valid_steps (128,) bool,
                                               frame_index (1,) int64 = f, image_path (1,) <U50
    DIR/<video_id>/depth/<key>_raw.npz         depth (H,W) float32 metres, 0 = unknown (when a depth PNG exists)
    DIR/<video_id>/depth/<key>.png             optional (depth_png=True): uint16 metres x 10000, clipped at 65535
    DIR/<video_id>/three_instructions.json     instruction_1..3 (when the video has instructions)

The upstream loader pairs ``images/*.png`` with ``samples/<stem>.npz`` (and ``depth/<stem>_raw.npz``
when present), reads ``keypoints``, ``traj`` and ``valid_steps``, and masks ``traj != -inf``.
Because it splits train/val at the episode level, making each video one episode keeps all triplets
of one video (which overlap in time) on the same side of the split. The reference code names samples
``<video>_<frame>``; the triplet key is used instead because, with overlapping fixed windows, one
frame can be a query frame of two chunks (the loader only pairs files by stem).

Invalid steps (see ``docs/exports.md``): steps after a point's last valid step are ``-inf`` (the
loader fills them with the last valid value and masks them out, its own convention). Interior and
leading gaps are, by default (``gaps="hold"``), filled with the neighbouring valid value (previous,
or the first valid one for leading gaps), because the loader turns the trajectory into step deltas
and an interior ``-inf`` would make infinite deltas at the next valid step. ``gaps="neginf"`` writes
``-inf`` at every invalid step instead. A point with no valid step is ``-inf`` throughout.

2D triplets are skipped by default. With ``include_2d=True`` they are written with a 2-channel
``traj`` (400,128,2): the upstream loader itself appends Z = 0 with mask False to 2-channel
trajectories. Their u, v are in each frame's own pixels (camera motion not compensated).
"""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np

from ..schema import TripletMeta, read_manifest
from .filters import Filters

HORIZON = 128
N_KPS = 400
STYLE_SLOTS = {  # instruction slot -> styles tried in order
    "instruction_1": ("imperative", "human"),
    "instruction_2": ("stepwise",),
    "instruction_3": ("natural", "human"),
}


def depth_png_x10000(depth_m: np.ndarray) -> np.ndarray:
    """Metres -> uint16 at 10000 per metre (the reference code's PNG encoding); unknown -> 0;
    beyond 6.5535 m clipped to 65535, never wrapped."""
    d = np.nan_to_num(np.asarray(depth_m, np.float64), nan=0.0, posinf=0.0, neginf=0.0)
    return np.clip(np.rint(d * 10000.0), 0, 65535).astype(np.uint16)


def map_instructions(instructions: list[dict]) -> dict[str, str]:
    """Our ``[{style, text}]`` -> ``instruction_1..3`` (see STYLE_SLOTS); empty slots are filled
    with texts not used yet, in their order; no texts -> {}."""
    texts = [(str(i.get("style", "")), str(i.get("text", "")).strip()) for i in instructions or []]
    texts = [(s, t) for s, t in texts if t]
    used: set[int] = set()
    out: dict[str, str] = {}
    for slot, styles in STYLE_SLOTS.items():
        for style in styles:
            j = next((j for j, (s, _) in enumerate(texts) if s == style and j not in used), None)
            if j is not None:
                out[slot] = texts[j][1]
                used.add(j)
                break
    for slot in STYLE_SLOTS:
        if slot not in out:
            j = next((j for j in range(len(texts)) if j not in used), None)
            if j is not None:
                out[slot] = texts[j][1]
                used.add(j)
    return {k: out[k] for k in STYLE_SLOTS if k in out}


def to_traj(trace: np.ndarray, valid: np.ndarray, real_steps: int, gaps: str = "hold",
            channels: int = 3) -> np.ndarray:
    """(N, S, 3) trace + (N, S) valid -> (N, 128, channels) float32, ``-inf`` padded (see module doc)."""
    if gaps not in ("hold", "neginf"):
        raise ValueError(f"gaps must be 'hold' or 'neginf', got {gaps!r}")
    N, S, _ = trace.shape
    S = min(S, real_steps, HORIZON)
    tr = np.asarray(trace, np.float64)[:, :S, :channels]
    ok = np.asarray(valid, bool)[:, :S] & np.all(np.isfinite(tr), -1)
    out = np.full((N, HORIZON, channels), -np.inf, np.float64)
    for k in range(N):
        idx = np.flatnonzero(ok[k])
        if idx.size == 0:
            continue
        last = idx[-1]
        if gaps == "neginf":
            out[k, idx] = tr[k, idx]
            continue
        # hold: index of the previous valid step (or the first valid one for leading gaps)
        src = np.maximum.accumulate(np.where(ok[k, : last + 1], np.arange(last + 1), -1))
        src[src < 0] = idx[0]
        out[k, : last + 1] = tr[k, src]
    return out.astype(np.float32)


def _write_png_rgb(path: Path, rgb_bgr: np.ndarray) -> None:
    ok, buf = cv2.imencode(".png", rgb_bgr)
    if not ok:
        raise OSError(f"could not encode {path}")
    path.write_bytes(buf.tobytes())


def export_episode(folder: Path, dest: Path, include_2d: bool = False, gaps: str = "hold",
                   depth_png: bool = False, filters: Filters | None = None) -> dict:
    """One video folder -> one episode folder, one sample per triplet of the manifest that ``filters``
    keeps (:mod:`traceforge.export.filters`). Returns ``{"samples": [...], "skipped": [...]}``."""
    from ..geometry import grid_points

    folder, dest = Path(folder), Path(dest)
    manifest = read_manifest(folder)
    if manifest is None or "triplets" not in manifest:
        raise ValueError(f"{folder}: no storage-contract v2/v3 manifest (re-run `traceforge process`)")
    written, skipped = [], []
    instructions = None
    for entry in manifest["triplets"]:
        key = entry["key"]
        meta = TripletMeta.model_validate(json.loads((folder / f"{key}.json").read_text())).model_dump()
        if instructions is None and meta.get("instructions"):
            instructions = map_instructions(meta["instructions"]) or None
        is3d = meta.get("mode") == "3d"
        if not is3d and not include_2d:
            skipped.append({"key": key, "why": "2d triplet (use include_2d)"})
            continue
        why = filters.check(folder, key, meta) if filters else None
        if why:
            skipped.append({"key": key, "why": f"filtered: {why}"})
            continue
        trace = np.load(folder / f"{key}.trace.npy")
        valid = np.load(folder / f"{key}.valid.npy")
        real = int((meta.get("retime") or {}).get("real_steps") or trace.shape[1])
        real = min(real, trace.shape[1], HORIZON)
        traj = to_traj(trace, valid, real, gaps, channels=3 if is3d else 2)
        W, H = meta["image_size"]
        grid = meta.get("grid") or [20, 20]
        kp = grid_points(int(W), int(H), int(grid[0])).astype(np.float32)
        if kp.shape[0] != trace.shape[0]:
            kp = np.asarray(trace[:, 0, :2], np.float32)
        valid_steps = np.zeros(HORIZON, bool)
        valid_steps[:real] = True
        for sub in ("images", "samples"):
            (dest / sub).mkdir(parents=True, exist_ok=True)
        bgr = cv2.imread(str(folder / f"{key}.rgb.jpg"), cv2.IMREAD_COLOR)
        if bgr is None:
            skipped.append({"key": key, "why": "reference frame unreadable"})
            continue
        _write_png_rgb(dest / "images" / f"{key}.png", bgr)
        np.savez_compressed(
            dest / "samples" / f"{key}.npz",
            keypoints=kp, traj=traj, traj_2d=np.ascontiguousarray(traj[..., :2]), valid_steps=valid_steps,
            frame_index=np.array([int(meta["ref_frame"])], np.int64),
            image_path=np.array([f"images/{key}.png"], dtype="<U50"))
        dpath = folder / f"{key}.depth.png"
        if dpath.exists():
            mm = cv2.imread(str(dpath), cv2.IMREAD_UNCHANGED)
            depth_m = mm.astype(np.float32) / 1000.0
            (dest / "depth").mkdir(exist_ok=True)
            np.savez_compressed(dest / "depth" / f"{key}_raw.npz", depth=depth_m)
            if depth_png:
                _write_png_rgb(dest / "depth" / f"{key}.png", depth_png_x10000(depth_m))
        written.append(key)
    if written and instructions:
        (dest / "three_instructions.json").write_text(json.dumps(instructions, indent=2) + "\n")
    return {"samples": written, "skipped": skipped}


def export_tracegen(out_root: Path | str, dest: Path | str, include_2d: bool = False, gaps: str = "hold",
                    depth_png: bool = False, filters: Filters | None = None) -> dict:
    """Every completed ``OUT/<video_id>`` -> ``dest/<video_id>/``. Returns a summary per video.

    Folders without a ``done`` manifest (failed inputs, ``.partial``) are skipped; an episode with
    no sample written (all chunks 2D, say) leaves no folder."""
    out_root, dest = Path(out_root), Path(dest)
    dest.mkdir(parents=True, exist_ok=True)
    summary: dict[str, dict] = {}
    for folder in sorted(p for p in out_root.iterdir() if p.is_dir() and not p.name.startswith(".")):
        m = folder / "manifest.json"
        if not m.exists():
            continue
        try:
            status = json.loads(m.read_text()).get("status")
        except json.JSONDecodeError:
            continue
        if status != "done":
            summary[folder.name] = {"samples": [], "skipped": [], "why": f"status {status}"}
            continue
        ep = dest / folder.name
        res = export_episode(folder, ep, include_2d=include_2d, gaps=gaps, depth_png=depth_png, filters=filters)
        if not res["samples"] and ep.exists():
            import shutil

            shutil.rmtree(ep, ignore_errors=True)
        summary[folder.name] = res
    return summary
