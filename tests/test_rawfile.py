"""Contract v3's chunk raw file: every triplet reads back exactly its v2 arrays, and v2 folders still read."""

from __future__ import annotations

import io
import json

import numpy as np

from traceforge.export.filters import iter_triplets
from traceforge.lift import image_space
from traceforge.rawfile import pack_chunk, read_raw
from traceforge.store import VideoWriter
from traceforge.types import Tracks

from exporttools import SPEC, write_known_out


def _raw(T: int, f: int, mode: str, seed: int) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    uv = (rng.random((T, 400, 2)) * 100).astype(np.float32)
    vis = rng.random((T, 400)) > 0.2
    raw = {"frames": np.arange(f, f + T), "uv": uv, "vis": vis,
           "conf": np.where(vis, rng.random((T, 400)), 0).astype(np.float32),
           "extra": rng.random((T, 400)).astype(np.float32)}  # a tracker's own per-point array travels along
    if mode == "2d":
        raw["uvz_ref"], _ = image_space(Tracks(uv=uv, vis=vis))
        raw["cam_from_ref"] = np.full((T, 4, 4), np.nan)
    else:
        raw["uvz_ref"] = rng.random((T, 400, 3)).astype(np.float32)
        raw["cam_from_ref"] = rng.random((T, 4, 4))
    return raw


def test_every_triplet_reads_back_its_arrays_bit_for_bit(tmp_path):
    raws = [_raw(20, 0, "3d", 0), _raw(15, 5, "2d", 1), _raw(10, 10, "3d", 2), _raw(8, 12, "2d", 3)]
    data, locs = pack_chunk(raws)
    assert [loc["rows"] for loc in locs] == [[0, 20], [20, 35], [35, 45], [45, 53]]
    assert [loc["rows_3d"] for loc in locs] == [[0, 20], None, [20, 30], None]  # 2D arrays are not stored
    np.savez_compressed(tmp_path / "c.chunk_raw.npz", **data)
    for r, loc in zip(raws, locs):
        got = read_raw(tmp_path, "unused", {"raw": dict(loc, file="c.chunk_raw.npz")})
        assert set(got) == set(r)
        for n in r:
            assert got[n].dtype == r[n].dtype and np.array_equal(got[n], r[n], equal_nan=True), n


def test_a_2d_triplet_whose_arrays_are_not_the_derived_ones_keeps_them():
    r = _raw(6, 0, "2d", 4)
    r["uvz_ref"][0, 0, 2] = 1.5  # one value off the rule: stored, not rebuilt
    _, locs = pack_chunk([r])
    assert locs[0]["rows_3d"] == [0, 6]


def test_written_folders_are_v3_and_v2_folders_still_load(tmp_path):
    out = tmp_path / "out"
    keys = write_known_out(out)
    v3 = {t.key: t.stats for t in iter_triplets(out)}
    assert list(v3) == keys and len(keys) == len(SPEC)
    # The same folders rewritten as contract v2 (raw.npz per triplet, no "raw" in the JSON) measure the same.
    for folder in (out / "vid_a", out / "vid_b"):
        for key in [k for k in keys if (folder / f"{k}.json").exists()]:
            meta = json.loads((folder / f"{key}.json").read_text())
            raw = read_raw(folder, key, meta)
            b = io.BytesIO()
            np.savez_compressed(b, **raw)
            (folder / f"{key}.raw.npz").write_bytes(b.getvalue())
            meta.pop("raw")
            meta["contract"] = 2
            (folder / f"{key}.json").write_text(json.dumps(meta))
        for p in folder.glob("*.chunk_raw.npz"):
            p.unlink()
    v2 = {t.key: t.stats for t in iter_triplets(out)}
    assert v2 == v3


def test_a_chunk_is_one_raw_file(tmp_path):
    from exporttools import _triplet

    w = VideoWriter(tmp_path, "v")
    rs = [_triplet(0, q, 10 * q, "2d", 1.0, 0.9, 5.0) for q in range(3)]
    for r in rs:
        r.meta["video_id"] = "v"
    w.write_chunk(0, rs, {})
    names = sorted(p.name for p in w.stage.iterdir())
    assert [n for n in names if n.endswith(".npz")] == ["v-0000-000000.chunk_raw.npz"]
