"""Set-up errors are one line a person can act on, with no traceback: a missing optional package,
missing weights, an unknown backend, a bad config value. Unexpected errors keep their traceback."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from traceforge.deps import available

REPO = Path(__file__).resolve().parents[1]


def _run(args: list[str], tmp_path: Path, env: dict | None = None) -> subprocess.CompletedProcess:
    e = {k: v for k, v in os.environ.items() if not k.startswith("TRACEFORGE_")}
    e.update(env or {})
    return subprocess.run([sys.executable, "-m", "traceforge.cli", *args], cwd=tmp_path, env=e, text=True,
                          capture_output=True, timeout=120)


@pytest.fixture(scope="module")
def clip(tmp_path_factory) -> Path:
    from traceforge.synthetic.render import SceneSpec, render
    from traceforge.synthetic.writers import write_video

    seq = render(SceneSpec(width=96, height=72, n_frames=12, camera="static", seed=1))
    return write_video(tmp_path_factory.mktemp("setup") / "clip.mp4", seq.rgb, seq.fps)


def _one_line(r: subprocess.CompletedProcess) -> str:
    assert r.returncode == 2, (r.returncode, r.stderr)
    assert "Traceback" not in r.stderr and "━" not in r.stderr, r.stderr  # no traceback, no progress bars
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1, lines
    return lines[0]


@pytest.mark.skipif(available("cotracker"), reason="the CoTracker package is installed here")
def test_tracker_without_its_package(clip, tmp_path):
    line = _one_line(_run(["process", str(clip), "--out", "o", "--tracker", "cotracker3"], tmp_path))
    assert line.startswith("traceforge process: tracker backend 'cotracker3' is unavailable")
    assert "pip install 'traceforge[learned]'" in line and "TRACEFORGE_COTRACKER_WEIGHTS" in line
    assert not (tmp_path / "o").exists()  # nothing was started


def test_tracker_without_its_weights(clip, tmp_path):
    """The package is there (a stand-in named ``cotracker``: the upstream package is not on PyPI), the
    weights are not: the line names the variable and says nothing is downloaded."""
    pkg = tmp_path / "standin" / "cotracker"
    pkg.mkdir(parents=True)
    (pkg / "__init__.py").write_text('"""Stand-in for the upstream CoTracker package (tests only)."""\n')
    env = {"PYTHONPATH": os.pathsep.join([str(tmp_path / "standin"), str(REPO)])}
    line = _one_line(_run(["process", str(clip), "--out", "o", "--tracker", "cotracker3"], tmp_path, env))
    assert "CoTracker3 weights are not configured: set TRACEFORGE_COTRACKER_WEIGHTS" in line
    assert "never downloads" in line
    env["TRACEFORGE_COTRACKER_WEIGHTS"] = str(tmp_path / "nope.pth")
    line = _one_line(_run(["process", str(clip), "--out", "o", "--tracker", "cotracker3"], tmp_path, env))
    assert f"weights not found at {tmp_path / 'nope.pth'} (from TRACEFORGE_COTRACKER_WEIGHTS)" in line


@pytest.mark.parametrize("args,needle", [
    (["--tracker", "kalman"], "unknown tracker backend 'kalman'; known:"),
    (["--pose", "lidar"], "unknown camera backend 'lidar'; known:"),
])
def test_unknown_backend(clip, tmp_path, args, needle):
    assert needle in _one_line(_run(["process", str(clip), "--out", "o", *args], tmp_path))


def test_bad_config_value(clip, tmp_path):
    (tmp_path / "c.json").write_text(json.dumps({"chunk": {"windw": 3}}))
    line = _one_line(_run(["process", str(clip), "--out", "o", "--config", "c.json"], tmp_path))
    assert "windw" in line


def test_summary_table_keeps_brackets(tmp_path):
    """rich markup must not swallow brackets ('[learned]', '[red]') in a name or reason in the table."""
    (tmp_path / "in").mkdir()
    (tmp_path / "in" / "take[red]1.mp4").write_bytes(b"")
    r = _run(["process", "in", "--out", "o"], tmp_path)
    assert r.returncode == 1, r.stderr
    row = [ln for ln in r.stdout.splitlines() if "failed" in ln and "│" in ln]
    assert row and "take[red]1.mp4" in row[0], r.stdout
    assert "take[red]1.mp4: file is empty" in (tmp_path / "o" / "take_red_1" / "manifest.json").read_text()
