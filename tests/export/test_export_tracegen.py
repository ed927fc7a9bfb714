"""TraceGen export: the episode layout read by jayLEE0301/TraceGen ``dataio/datasets.py``.

The loader's reading logic is emulated here (glob ``images/*.png``, pair ``samples/<stem>.npz`` and
``depth/<stem>_raw.npz``, read ``keypoints``/``traj``/``valid_steps``, mask ``traj != -inf``, fill
after the last valid step, episode-level split). When a TraceGen checkout is given in
``TRACEGEN_SRC`` and torch is importable, the upstream ``EpisodePointDataset`` is used as well.
"""

from __future__ import annotations

import json
import os
import random
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from traceforge.pipeline import process_input
from traceforge.synthetic.writers import write_tum, write_video

from scenetools import fixed_config

# 48 frames in 24-frame windows, query stride 5: triplets at these reference frames
REFS = [0, 5, 10, 15, 24, 29, 34, 39]



@pytest.fixture(scope="module")
def out(rgbd_scene, tmp_path_factory):
    seq = rgbd_scene
    root = tmp_path_factory.mktemp("tg")
    for name in ("scene_a", "scene_b"):
        write_tum(root / name, seq.rgb, seq.depth, seq.K, seq.fps, cam_from_world=seq.cam_from_world)
    (root / "scene_a.json").write_text(json.dumps({"instruction": "push the box to the left"}))
    write_video(root / "clip.mp4", seq.rgb[:24], seq.fps)
    o = root / "out"
    for name in ("scene_a", "scene_b"):
        assert process_input(root / name, o, name, fixed_config())["n_3d"] == 8
    cfg2d = fixed_config(pose="none")  # the RGB-only clip stands for a 2D chunk
    assert process_input(root / "clip.mp4", o, "clip", cfg2d)["n_2d"] == 4
    return o


def emulate_loader(dataset_dir: Path, val_split: float = 0.1, seed: int = 42) -> dict:
    """What EpisodePointDataset reads (separate-files layout), without torch."""
    episodes = sorted(d for d in dataset_dir.iterdir() if d.is_dir())
    rng_eps = episodes.copy()
    random.seed(seed)
    random.shuffle(rng_eps)
    n_val = int(len(rng_eps) * val_split)
    split = {"train": rng_eps[: len(rng_eps) - n_val], "val": rng_eps[len(rng_eps) - n_val:]}
    samples = {}
    for ep in episodes:
        img_dir, npz_dir, depth_dir = ep / "images", ep / "samples", ep / "depth"
        if not img_dir.exists() or not npz_dir.exists():
            continue
        for img in sorted(img_dir.glob("*.png")):
            npz = npz_dir / f"{img.stem}.npz"
            if not npz.exists():
                continue
            depth = depth_dir / f"{img.stem}_raw.npz"
            d = np.load(npz)
            traj = d["traj"]
            mask = traj != -np.inf
            filled = traj.copy()
            for k in range(traj.shape[0]):
                m = np.isfinite(traj[k, :, 0])
                if m.any():
                    last = np.flatnonzero(m)[-1]
                    filled[k, last + 1:] = traj[k, last]
            texts = []
            tf = ep / "three_instructions.json"
            if tf.exists():
                t = json.loads(tf.read_text())
                texts = [str(t[k]).strip() for k in ("instruction_1", "instruction_2", "instruction_3") if k in t]
            samples[(ep.name, img.stem)] = {
                "image": cv2.imread(str(img)), "keypoints": d["keypoints"], "traj": traj, "mask": mask,
                "filled": filled, "valid_steps": int(d["valid_steps"].sum()),
                "depth": np.load(depth)["depth"] if depth.exists() else None, "texts": texts, "npz": d}
    return {"split": split, "samples": samples}


def test_tracegen_layout_and_reading(out, tmp_path):
    from traceforge.export.cli import main

    dest = tmp_path / "tg"
    assert main(["export", "tracegen", str(out), "-o", str(dest)]) == 0
    assert sorted(p.name for p in dest.iterdir()) == ["scene_a", "scene_b"]  # the 2D-only video is skipped
    r = emulate_loader(dest)
    ids = sorted(r["samples"])
    # one sample per triplet, named by its key
    assert ids == [(v, f"{v}-{f // 24:04d}-{f:06d}") for v in ("scene_a", "scene_b") for f in REFS]
    # episode-level split: every triplet of a video is on one side
    assert sum(len(v) for v in r["split"].values()) == 2
    for (vid, key), s in r["samples"].items():
        folder = out / vid
        meta = json.loads((folder / f"{key}.json").read_text())
        trace = np.load(folder / f"{key}.trace.npy")
        valid = np.load(folder / f"{key}.valid.npy")
        d = s["npz"]
        assert set(d.files) == {"keypoints", "traj", "traj_2d", "valid_steps", "frame_index", "image_path"}
        assert d["keypoints"].shape == (400, 2) and d["keypoints"].dtype == np.float32
        assert d["traj"].shape == (400, 128, 3) and d["traj"].dtype == np.float32
        assert d["traj_2d"].shape == (400, 128, 2) and d["valid_steps"].shape == (128,)
        assert d["valid_steps"].dtype == bool and s["valid_steps"] == meta["retime"]["real_steps"] == 32
        assert d["frame_index"].dtype == np.int64 and d["frame_index"].tolist() == [meta["ref_frame"]]
        assert meta["ref_frame"] == int(key[-6:])  # frame_index = f, the triplet's own frame
        assert d["image_path"].dtype == np.dtype("<U50") and d["image_path"][0] == f"images/{key}.png"
        # steps 32.. are padding
        assert np.all(d["traj"][:, 32:] == -np.inf) and not s["mask"][:, 32:].any()
        # valid steps are copied exactly; u, v of step 0 are the keypoints
        assert np.array_equal(d["traj"][:, :32][valid], trace[valid])
        ok0 = valid[:, 0]
        assert np.allclose(d["keypoints"][ok0], trace[ok0, 0, :2], atol=1e-3)
        # hold: no -inf before a point's last valid step, so the loader's step deltas are finite
        f = s["filled"]
        has = valid.any(1)
        assert np.all(np.isfinite(f[has])) and np.all(np.isfinite(np.diff(f[has], axis=1)))
        assert np.all(d["traj"][~has] == -np.inf)
        # image = the reference frame; depth in metres
        ref = cv2.imread(str(folder / f"{key}.rgb.jpg"))
        assert np.array_equal(s["image"], ref)
        mm = cv2.imread(str(folder / f"{key}.depth.png"), cv2.IMREAD_UNCHANGED)
        assert s["depth"].dtype == np.float32 and np.allclose(s["depth"], mm / 1000.0)
        assert s["texts"] == (["push the box to the left"] * 1 if vid == "scene_a" else [])
    assert not (dest / "scene_b" / "three_instructions.json").exists()


def test_tracegen_options(out, tmp_path):
    from traceforge.export.tracegen import export_tracegen

    dest = tmp_path / "tg2"
    summ = export_tracegen(out, dest, include_2d=True, gaps="neginf", depth_png=True)
    assert sorted(p.name for p in dest.iterdir()) == ["clip", "scene_a", "scene_b"]
    assert summ["clip"]["samples"] == [f"clip-0000-{f:06d}" for f in (0, 5, 10, 15)]
    d2 = np.load(dest / "clip" / "samples" / "clip-0000-000005.npz")
    assert d2["traj"].shape == (400, 128, 2)  # the loader appends Z = 0 with mask False itself
    assert not (dest / "clip" / "depth").exists()
    key = "scene_a-0001-000029"
    valid = np.load(out / "scene_a" / f"{key}.valid.npy")
    d = np.load(dest / "scene_a" / "samples" / f"{key}.npz")
    assert np.array_equal(np.isfinite(d["traj"][:, :32, 0]), valid)  # neginf: every invalid step is -inf
    png = cv2.imread(str(dest / "scene_a" / "depth" / f"{key}.png"), cv2.IMREAD_UNCHANGED)
    mm = cv2.imread(str(out / "scene_a" / f"{key}.depth.png"), cv2.IMREAD_UNCHANGED)
    assert png.dtype == np.uint16 and np.array_equal(png, np.clip(mm.astype(np.int64) * 10, 0, 65535))


def test_helpers():
    from traceforge.export.tracegen import depth_png_x10000, map_instructions, to_traj

    d = depth_png_x10000(np.array([[0.0, 1.0, 6.5535, 7.0, np.nan, 70.0]]))
    assert d.tolist() == [[0, 10000, 65535, 65535, 0, 65535]]  # clipped, never wrapped
    m = map_instructions([{"style": "natural", "text": "could you push it"}, {"style": "imperative", "text": "Push it."},
                          {"style": "stepwise", "text": "1. reach 2. push"}])
    assert m == {"instruction_1": "Push it.", "instruction_2": "1. reach 2. push", "instruction_3": "could you push it"}
    assert map_instructions([{"style": "human", "text": "pick up the cup"}]) == {"instruction_1": "pick up the cup"}
    assert map_instructions([]) == {}
    tr = np.arange(2 * 5 * 3, dtype=np.float32).reshape(2, 5, 3)
    va = np.array([[False, True, False, True, False], [False] * 5])
    t = to_traj(tr, va, 5)
    assert t.shape == (2, 128, 3)
    assert np.array_equal(t[0, :4], tr[0, [1, 1, 1, 3]]) and np.all(t[0, 4:] == -np.inf) and np.all(t[1] == -np.inf)
    t = to_traj(tr, va, 5, gaps="neginf")
    assert np.array_equal(np.isfinite(t[0, :5, 0]), va[0])
    t = to_traj(tr, np.ones((2, 5), bool), 3)  # real_steps < steps: the rest is padding
    assert np.all(np.isfinite(t[:, :3])) and np.all(t[:, 3:] == -np.inf)


def test_upstream_loader(out, tmp_path):
    """Upstream EpisodePointDataset on the export (needs TRACEGEN_SRC=<checkout> and torch)."""
    src = os.environ.get("TRACEGEN_SRC")
    if not src or not (Path(src) / "dataio" / "datasets.py").exists():
        pytest.skip("upstream TraceGen not available: set TRACEGEN_SRC to a checkout of jayLEE0301/TraceGen "
                    "(its loader also needs torch, PIL and tqdm); the emulated reader above covers the layout")
    torch = pytest.importorskip("torch")
    pytest.importorskip("tqdm")
    import importlib.util

    from traceforge.export.tracegen import export_tracegen

    dest = tmp_path / "tg"
    export_tracegen(out, dest)
    # datasets.py alone (the package's __init__ also imports its torchvision transforms)
    spec = importlib.util.spec_from_file_location("tracegen_datasets", Path(src) / "dataio" / "datasets.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)

    def identity(image, keypoints, trajectories, depth):  # the loader's transform contract, no resizing
        return {"image": torch.from_numpy(np.asarray(image, np.float32)).permute(2, 0, 1), "keypoints": keypoints,
                "trajectories": trajectories, "depth": None if depth is None else torch.from_numpy(depth)[None]}

    ds = mod.EpisodePointDataset([str(dest)], split="train", val_split=0.0, use_cache=False, transform=identity,
                                 cache_dir=str(tmp_path / "cache"))
    info = ds.get_episode_info()
    assert info["num_episodes"] == 2 and info["num_samples"] == 2 * len(REFS)
    frames = []
    for i in range(len(ds)):  # every sample loads (the loader would silently skip to the next on error)
        item = ds[i]
        frames.append((item["episode_id"], item["frame_id"]))
        assert item["trajectory"].shape == (400, ds.trajectory_horizon + 1, 3) and item["is_depth_valid"] == 1
        assert int(item["valid_steps"]) == 32 and item["trajectory_mask"][:, :32].any()
    assert len(set(frames)) == len(ds)
