"""Export ``OUT`` to a LeRobotDataset (format ``v3.0``, the one ``lerobot`` 0.4 to 0.6 reads and writes).

One **episode per chunk**, one **frame per triplet**, in reference-frame order; ``fps`` is the source
fps divided by the query stride, so frame i of an episode sits at ``i / fps`` seconds, its reference
frame's own time from the chunk start. Layout (field by field in ``docs/exports.md``)::

    DIR/meta/info.json                         codebase_version v3.0, fps, features, totals, paths
    DIR/meta/tasks.parquet                     index "task" (text), column task_index
    DIR/meta/episodes/chunk-000/file-000.parquet   one row per episode (+ TraceForge's columns)
    DIR/data/chunk-000/file-NNN.parquet        one row per frame (a new file past ~100 MB, at an episode end)

``DIR`` is replaced when it holds an earlier export (``meta/info.json``); any other non-empty folder
is refused.

Files are written with Hugging Face ``datasets`` (the library LeRobot itself reads them with), so the
parquet schemas carry the same feature types LeRobot declares (``Image``, ``Array2D``, ``Array3D``).
"""

from __future__ import annotations

import json
import logging
import shutil
from pathlib import Path

import numpy as np

from .filters import Filters, Triplet, iter_triplets

log = logging.getLogger(__name__)
CODEBASE_VERSION = "v3.0"
CHUNKS_SIZE = 1000  # files per chunk folder (LeRobot's default)
FILE_MB = 100  # data file size past which the next episode starts a new file (LeRobot's default)
DATA_PATH = "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
STYLE_FALLBACK = ("imperative", "human", "natural", "stepwise")
NO_TASK = "(no instruction)"


def pick_instruction(instructions: list[dict], style: str) -> str:
    """The text of ``style``, else of the first style of STYLE_FALLBACK present, else any, else NO_TASK."""
    texts = [(i.get("style"), str(i.get("text", "")).strip()) for i in instructions or []]
    texts = [(s, t) for s, t in texts if t]
    for want in (style, *STYLE_FALLBACK):
        for s, t in texts:
            if s == want:
                return t
    return texts[0][1] if texts else NO_TASK


def features(W: int, H: int) -> dict:
    """LeRobot's ``features`` for frames of size W x H (info.json)."""
    f = {
        "observation.image": {"dtype": "image", "shape": [H, W, 3], "names": ["height", "width", "channels"]},
        "observation.depth": {"dtype": "float32", "shape": [H, W], "names": ["height", "width"]},
        "trace": {"dtype": "float32", "shape": [400, 32, 3], "names": ["point", "step", "uvz"]},
        "trace_valid": {"dtype": "bool", "shape": [400, 32], "names": ["point", "step"]},
        "ref_frame": {"dtype": "int64", "shape": [1], "names": None},
    }
    for k, dt in (("timestamp", "float32"), ("frame_index", "int64"), ("episode_index", "int64"),
                  ("index", "int64"), ("task_index", "int64")):
        f[k] = {"dtype": dt, "shape": [1], "names": None}
    return f


def hf_features(feats: dict):
    """The ``datasets.Features`` matching LeRobot's mapping of each feature (image, scalar, 2D, 3D)."""
    import datasets

    out = {}
    for k, ft in feats.items():
        shape = tuple(ft["shape"])
        if ft["dtype"] == "image":
            out[k] = datasets.Image()
        elif shape == (1,):
            out[k] = datasets.Value(ft["dtype"])
        elif len(shape) == 2:
            out[k] = datasets.Array2D(shape=shape, dtype=ft["dtype"])
        else:
            out[k] = datasets.Array3D(shape=shape, dtype=ft["dtype"])
    return datasets.Features(out)


def _episodes(out_root: Path, filters: Filters | None) -> list[list[Triplet]]:
    """The kept triplets grouped by (video, chunk), each group in reference-frame order."""
    groups: dict[tuple[str, int], list[Triplet]] = {}
    for t in iter_triplets(out_root, filters, stats=False):
        groups.setdefault((t.folder.name, t.meta["chunk"]), []).append(t)
    return [sorted(g, key=lambda t: t.meta["ref_frame"]) for g in groups.values()]


def dataset_fps(episodes: list[list[Triplet]]) -> float:
    """Source fps / query stride (from each video's resolved config), the same for every episode."""
    from ..schema import read_manifest

    seen = {}
    for ep in episodes:
        folder = ep[0].folder
        if folder not in seen:
            cfg = (read_manifest(folder) or {}).get("config") or {}
            stride = int((cfg.get("chunk") or {}).get("query_stride") or 0) or 1  # 0: one triplet per chunk
            seen[folder] = round(float(ep[0].meta["fps"]) / stride, 6)
    fps = set(seen.values())
    if len(fps) > 1:
        raise ValueError("the videos have different fps / query stride (" + ", ".join(
            f"{f.name}: {v:g}" for f, v in seen.items()) + "); export them separately (OUT/<video_id> is accepted too)")
    return fps.pop()


def _frame(t: Triplet) -> dict:
    import cv2

    W, H = t.meta["image_size"]
    depth = np.zeros((H, W), np.float32)
    if t.path("depth.png").exists():
        depth = cv2.imread(str(t.path("depth.png")), cv2.IMREAD_UNCHANGED).astype(np.float32) / 1000.0
    return {"observation.image": {"bytes": t.path("rgb.jpg").read_bytes(), "path": None},
            "observation.depth": depth, "trace": np.load(t.path("trace.npy")).astype(np.float32),
            "trace_valid": np.load(t.path("valid.npy")).astype(bool), "ref_frame": int(t.meta["ref_frame"])}


def _to_parquet(ds, path: Path) -> None:
    """``ds.to_parquet`` without its progress bar (library code does not write to the terminal)."""
    import datasets

    was = datasets.is_progress_bar_enabled()
    datasets.disable_progress_bars()
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        ds.to_parquet(str(path))
    finally:
        if was:
            datasets.enable_progress_bars()


def _write(rows: list[dict], feats, path: Path) -> None:
    import datasets

    _to_parquet(datasets.Dataset.from_dict({k: [r[k] for r in rows] for k in feats}, features=feats), path)


def export_lerobot(out_root: Path | str, dest: Path | str, repo_id: str = "traceforge/export",
                   instruction_style: str = "imperative", filters: Filters | None = None) -> dict:
    """Write ``dest`` from every done ``OUT/<video_id>`` (see the module docstring); returns a summary."""
    import datasets
    import pandas as pd

    out_root, dest = Path(out_root), Path(dest)
    episodes = _episodes(out_root, filters)
    if not episodes:
        raise ValueError(f"{out_root}: no triplet to export (no done output, or the filters kept none)")
    sizes = {tuple(ep[0].meta["image_size"]) for ep in episodes}
    if len(sizes) > 1:
        raise ValueError(f"{out_root}: frames of several sizes {sorted(sizes)}; LeRobot features have one shape "
                         "(export each size separately: OUT/<video_id> is accepted too)")
    (W, H), fps = sizes.pop(), dataset_fps(episodes)
    feats = features(W, H)
    hf = hf_features(feats)
    if dest.exists() and any(dest.iterdir()):
        if not (dest / "meta" / "info.json").is_file():  # never wipe a folder that is not an earlier export
            raise ValueError(f"{dest} exists and is not a LeRobot dataset; give a new or empty folder")
        shutil.rmtree(dest)
    tasks: dict[str, int] = {}
    rows, ep_rows, index, file_index, nbytes = [], [], 0, 0, 0
    for e, ep in enumerate(episodes):
        instr = ep[0].meta.get("instructions") or []
        task = pick_instruction(instr, instruction_style)
        ti = tasks.setdefault(task, len(tasks))
        start = index
        for i, t in enumerate(ep):
            rows.append(dict(_frame(t), timestamp=np.float32(i / fps), frame_index=i, episode_index=e,
                             index=index, task_index=ti))
            nbytes += rows[-1]["observation.depth"].nbytes + rows[-1]["trace"].nbytes
            index += 1
        ep_rows.append({"episode_index": e, "tasks": [task], "length": len(ep),
                        "data/chunk_index": file_index // CHUNKS_SIZE, "data/file_index": file_index % CHUNKS_SIZE,
                        "dataset_from_index": start, "dataset_to_index": index,
                        "meta/episodes/chunk_index": 0, "meta/episodes/file_index": 0,
                        "video_id": ep[0].folder.name, "chunk": int(ep[0].meta["chunk"]),
                        "triplet_keys": [t.key for t in ep], "instructions": json.dumps(instr)})
        if nbytes >= FILE_MB * 2**20 or e == len(episodes) - 1:  # an episode never spans two files
            _write(rows, hf, dest / DATA_PATH.format(chunk_index=file_index // CHUNKS_SIZE,
                                                     file_index=file_index % CHUNKS_SIZE))
            rows, file_index, nbytes = [], file_index + 1, 0
    meta = dest / "meta"
    _to_parquet(datasets.Dataset.from_list(ep_rows), meta / "episodes/chunk-000/file-000.parquet")
    pd.DataFrame({"task_index": list(tasks.values())}, index=pd.Index(list(tasks), name="task")).to_parquet(
        meta / "tasks.parquet")
    info = {"codebase_version": CODEBASE_VERSION, "robot_type": None, "total_episodes": len(episodes),
            "total_frames": index, "total_tasks": len(tasks), "chunks_size": CHUNKS_SIZE,
            "data_files_size_in_mb": FILE_MB, "video_files_size_in_mb": 200,
            "fps": int(fps) if float(fps).is_integer() else fps, "splits": {"train": f"0:{len(episodes)}"},
            "data_path": DATA_PATH, "video_path": None,
            "features": feats}
    (meta / "info.json").write_text(json.dumps(info, indent=4) + "\n")
    log.info("lerobot export %s: %d episodes, %d frames", repo_id, len(episodes), index)
    return {"output": str(dest), "repo_id": repo_id, "episodes": len(episodes), "frames": index,
            "tasks": len(tasks), "fps": info["fps"]}
