"""``traceforge process`` on a clip whose container lists more frames than decode (issue 32): the
shortfall is warned about once, not once per pass over the frames."""

from __future__ import annotations

import subprocess
import sys

from svc_helpers import REPO


def test_a_short_decode_is_warned_once(tmp_path):
    from traceforge.synthetic.render import SceneSpec, render
    from traceforge.synthetic.writers import write_video

    # Motion early in the clip: the events pass and the chunks' pass both read to the end.
    seq = render(SceneSpec(width=160, height=120, n_frames=32, camera="orbit", object_motion=[(4, 20)], seed=5))
    data = write_video(tmp_path / "clip.mp4", seq.rgb, seq.fps).read_bytes()
    cut = tmp_path / "cut.mp4"
    cut.write_bytes(data[: len(data) - 200])  # the last frames' bytes are gone; the index still lists them
    # Event chunking reads the frames twice (a cheap first pass finds the events).
    r = subprocess.run([sys.executable, "-m", "traceforge", "process", str(cut), "--out", str(tmp_path / "out")],
                       cwd=REPO, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-2000:]
    lines = [ln for ln in r.stderr.splitlines() if "decoding stopped" in ln]
    assert len(lines) == 1, r.stderr[-3000:]
    assert "the container lists 32 frames (file truncated?)" in lines[0]
