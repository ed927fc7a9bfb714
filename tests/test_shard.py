"""`--shard I/N`: N shards partition a batch's inputs exactly, and stay put when the corpus grows."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from traceforge.batch import plan
from traceforge.shard import Shard, parse_shard
from traceforge.store import PARTIAL, clean_partials

from scenetools import video_dir


def _corpus(root: Path, n: int) -> Path:
    """n inputs (never opened by the plan), two of them with one stem so that ids collide (x, x_2)."""
    for i in range(n):
        sub = root / f"part{i % 3}"
        sub.mkdir(parents=True, exist_ok=True)
        (sub / f"clip{i:03d}.mp4").write_bytes(b"")
    (root / "part0" / "x.mp4").write_bytes(b"")
    (root / "part1" / "x.mp4").write_bytes(b"")
    return root


def _ids(root: Path, out: Path, shard: Shard | None) -> list[str]:
    todo, skipped = plan([root], out, False, shard)
    return [vid for _, vid in todo] + [r.video_id for r in skipped]


@pytest.mark.parametrize("n", [1, 2, 3, 7])
def test_shards_partition_the_inputs_exactly(tmp_path, n):
    root = _corpus(tmp_path / "in", 60)
    everything = _ids(root, tmp_path / "out", None)
    assert len(everything) == 62 and {"x", "x_2"} <= set(everything)
    shards = [_ids(root, tmp_path / "out", Shard(i, n)) for i in range(n)]
    assert sorted(sum(shards, [])) == sorted(everything)  # each input in exactly one shard
    if n > 1:
        assert all(shards), "a shard of 62 inputs came out empty"


def test_a_grown_corpus_keeps_every_input_in_its_shard(tmp_path):
    root = _corpus(tmp_path / "in", 40)
    before = {i: set(_ids(root, tmp_path / "out", Shard(i, 4))) for i in range(4)}
    for i in range(40, 55):
        (root / "part2" / f"clip{i:03d}.mp4").write_bytes(b"")
    after = {i: set(_ids(root, tmp_path / "out", Shard(i, 4))) for i in range(4)}
    assert all(before[i] <= after[i] for i in range(4))


@pytest.mark.parametrize("spec", ["3", "2/2", "-1/4", "a/b", "1/0"])
def test_bad_shard_specs_are_one_clear_line(spec):
    with pytest.raises(ValueError, match="--shard"):
        parse_shard(spec)


def test_a_shard_cleans_only_its_own_staging(tmp_path):
    shard = Shard(0, 2)
    mine, theirs = next(f"v{i}" for i in range(99) if shard.owns(f"v{i}")), next(
        f"v{i}" for i in range(99) if not shard.owns(f"v{i}"))
    for vid in (mine, theirs):
        (tmp_path / PARTIAL / f"{vid}.abcd1234").mkdir(parents=True)
    assert clean_partials(tmp_path, shard.owns) == 1
    assert [p.name for p in (tmp_path / PARTIAL).iterdir()] == [f"{theirs}.abcd1234"]


def test_two_shard_runs_make_the_whole_batch(small_clip, tmp_path):
    d = video_dir(tmp_path / "in", small_clip, 3)
    out = tmp_path / "out"
    owned = {i: [f"v{j}" for j in range(3) if Shard(i, 2).owns(f"v{j}")] for i in range(2)}
    for i in range(2):
        r = subprocess.run([sys.executable, "-m", "traceforge", "process", str(d), "--out", str(out),
                            "--shard", f"{i}/2", "--chunking", "fixed"], capture_output=True, text=True, timeout=300)
        assert r.returncode == 0, r.stdout + r.stderr
        assert sorted(p.name for p in out.iterdir() if (p / "manifest.json").exists()) == sorted(
            sum((owned[j] for j in range(i + 1)), []))
    bad = subprocess.run([sys.executable, "-m", "traceforge", "process", str(d), "--out", str(out), "--shard", "2/2"],
                         capture_output=True, text=True, timeout=60)
    assert bad.returncode != 0 and bad.stderr.strip().count("\n") == 0 and "0 <= I < N" in bad.stderr


@pytest.fixture(scope="module")
def small_clip(scene):
    return scene(width=160, height=120, n_frames=12, camera="orbit", object_motion=[(2, 10)], seed=7)
