"""LeRobot export (format v3.0) of a hand-built output: every frame is compared with our files.

The dataset is read back twice: with Hugging Face ``datasets`` from the parquet files alone (the
feature types must come from the files), and with lerobot's own ``LeRobotDataset(repo_id, root=DIR)``
offline where lerobot imports (it does not in the project's venv: lerobot >= 0.5 needs Python >= 3.12
and torch < 2.12, see docs/exports.md).
"""

from __future__ import annotations

import json
import os

import cv2
import numpy as np
import pytest

from traceforge.export.cli import main as export_main

from exporttools import SPEC, write_known_out

pytest.importorskip("datasets", reason="the lerobot extra (datasets, pandas, pyarrow) is not installed")


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    root = tmp_path_factory.mktemp("lr")
    keys = write_known_out(root / "out")
    dest = root / "ds"
    assert export_main(["export", "lerobot", str(root / "out"), "-o", str(dest), "--repo-id", "tf/test",
                        "--instruction-style", "imperative"]) == 0
    return root / "out", dest, keys


def our_frame(out, key):
    vid = key.split("-")[0]
    f = out / vid
    d = f / f"{key}.depth.png"
    depth = cv2.imread(str(d), cv2.IMREAD_UNCHANGED).astype(np.float32) / 1000 if d.exists() else None
    rgb = cv2.cvtColor(cv2.imread(str(f / f"{key}.rgb.jpg")), cv2.COLOR_BGR2RGB)
    return {"meta": json.loads((f / f"{key}.json").read_text()), "rgb": rgb, "depth": depth,
            "trace": np.load(f / f"{key}.trace.npy"), "valid": np.load(f / f"{key}.valid.npy")}


def expected_rows(keys):
    """(key, episode, frame_index) in dataset order: one episode per (video, chunk), ref-frame order."""
    eps: dict = {}
    for key, (vid, k, *_) in zip(keys, SPEC):
        eps.setdefault((vid, k), []).append(key)
    return [(key, e, i) for e, ks in enumerate(eps.values()) for i, key in enumerate(ks)]


def test_info_and_meta(exported):
    out, dest, keys = exported
    info = json.loads((dest / "meta/info.json").read_text())
    assert info["codebase_version"] == "v3.0" and info["fps"] == 2  # 20 fps / query stride 10
    assert info["total_episodes"] == 3 and info["total_frames"] == 6 and info["total_tasks"] == 1
    assert info["features"]["trace"] == {"dtype": "float32", "shape": [400, 32, 3], "names": ["point", "step", "uvz"]}
    assert info["features"]["observation.image"]["shape"] == [120, 160, 3]
    import pandas as pd

    tasks = pd.read_parquet(dest / "meta/tasks.parquet")
    assert list(tasks.index) == ["push it"] and tasks.index.name == "task"  # the imperative text
    eps = pd.read_parquet(dest / "meta/episodes/chunk-000/file-000.parquet")
    assert list(eps["length"]) == [2, 2, 2] and list(eps["dataset_to_index"]) == [2, 4, 6]
    assert json.loads(eps["instructions"][0]) == [{"style": "human", "text": "push the box"},
                                                  {"style": "imperative", "text": "push it"}]
    assert [list(k) for k in eps["triplet_keys"]] == [keys[0:2], keys[2:4], keys[4:6]]


def test_parquet_read_with_datasets(exported):
    import datasets

    out, dest, keys = exported
    ds = datasets.Dataset.from_parquet(str(dest / "data/chunk-000/file-000.parquet"))
    assert isinstance(ds.features["observation.image"], datasets.Image)
    assert isinstance(ds.features["trace"], datasets.Array3D)
    ds = ds.with_format("numpy")
    for row, (key, e, i) in zip(ds, expected_rows(keys), strict=True):
        ours = our_frame(out, key)
        assert (row["episode_index"], row["frame_index"], row["ref_frame"]) == (e, i, ours["meta"]["ref_frame"])
        assert row["timestamp"] == pytest.approx(i / 2)
        np.testing.assert_array_equal(row["trace"], ours["trace"])  # NaN where invalid, as stored
        np.testing.assert_array_equal(row["trace_valid"], ours["valid"])
        np.testing.assert_array_equal(row["observation.depth"], ours["depth"] if ours["depth"] is not None
                                      else np.zeros((120, 160), np.float32))


def test_loaded_by_lerobot(exported):
    try:
        from lerobot.datasets.lerobot_dataset import LeRobotDataset
    except Exception as e:  # SyntaxError on Python < 3.12, ImportError without torch/torchvision
        pytest.skip(f"lerobot's LeRobotDataset does not import here ({type(e).__name__}: {e}); see docs/exports.md")
    out, dest, keys = exported
    os.environ["HF_HUB_OFFLINE"] = "1"
    ds = LeRobotDataset("tf/test", root=dest)
    assert len(ds) == 6 and ds.num_episodes == 3 and ds.fps == 2
    for j, (key, e, i) in enumerate(expected_rows(keys)):
        item = ds[j]
        ours = our_frame(out, key)
        assert item["task"] == "push it"
        assert int(item["episode_index"]) == e and int(item["frame_index"]) == i
        img = item["observation.image"].numpy()  # (3, H, W) float in [0, 1]
        np.testing.assert_allclose(np.moveaxis(img, 0, -1) * 255, ours["rgb"], atol=0.5)
        np.testing.assert_array_equal(item["trace"].numpy(), ours["trace"])
        np.testing.assert_array_equal(item["trace_valid"].numpy(), ours["valid"])
        if ours["depth"] is not None:
            np.testing.assert_array_equal(item["observation.depth"].numpy(), ours["depth"])


def test_errors(exported, tmp_path, capsys):
    out, dest, keys = exported
    assert export_main(["export", "lerobot", str(out), "-o", str(tmp_path / "x"), "--min-conf", "2"]) == 2
    assert "the filters kept none" in capsys.readouterr().err
    assert export_main(["export", "lerobot", str(tmp_path / "nope"), "-o", str(tmp_path / "x")]) == 2
    assert "is not a folder" in capsys.readouterr().err
    # a non-empty folder that is not an earlier export is never replaced
    assert export_main(["export", "lerobot", str(out), "-o", str(out)]) == 2
    assert "is not a LeRobot dataset" in capsys.readouterr().err and (out / "vid_a" / "manifest.json").is_file()
    assert export_main(["export", "lerobot", str(out), "-o", str(dest)]) == 0  # an earlier export is replaced
