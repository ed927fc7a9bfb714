"""Every registered chunker (:data:`traceforge.registry.CHUNKERS`) against the synthetic scene's ground
truth. A new chunker is one module in ``traceforge/chunking/methods/`` plus its entry in ``EXPECTED``."""

from __future__ import annotations

from itertools import islice
from pathlib import Path

import pytest

from traceforge.config import Config
from traceforge.registry import CHUNKERS, chunker_names
from traceforge.types import Frame, SourceInfo

from test_events_synthetic import MOTIONS, N_FRAMES, check_against_truth


def _fixed(spans):
    """chunk.window frames every chunk.window frames (stride 0), from frame 0, to the last frame."""
    w = Config().chunk.window
    assert spans == [(s, min(s + w, N_FRAMES)) for s in range(0, N_FRAMES, w)]


# The chunker's spans on the scene below, checked against what it promises.
EXPECTED = {
    "events": lambda spans: check_against_truth(spans, MOTIONS),  # the box's true motion intervals
    "fixed": _fixed,
}


def test_every_chunker_has_its_contract_entry():
    assert set(chunker_names()) == set(EXPECTED), "add the new chunker's expectation to EXPECTED"


@pytest.mark.parametrize("name", chunker_names())
def test_chunker_contract(scene, name):
    seq = scene(width=320, height=240, n_frames=N_FRAMES, camera="orbit", object_motion=MOTIONS, seed=2)
    info = SourceInfo(path=Path("scene"), kind="synthetic", fps=seq.fps, width=320, height=240,
                      n_frames=N_FRAMES, instruction="move the box")
    passes = []

    def first_pass():
        passes.append(1)
        return (Frame(index=i, time=i / seq.fps, rgb=rgb) for i, rgb in enumerate(seq.rgb))

    cfg = Config()
    cfg.chunk.method = name
    entry = CHUNKERS.get(name)
    assert entry.summary, "the chunker's class docstring gives its one-line summary"
    chunks, summary = entry.cls(cfg).plan(info, first_pass)
    chunks = list(islice(chunks, 1000))  # a chunker may yield endlessly; the clip assembler stops at the end
    assert summary["method"] == name and len(passes) <= 1
    assert chunks and [c.index for c in chunks] == list(range(len(chunks)))
    assert all(c.start < c.end for c in chunks)
    assert [c.start for c in chunks] == sorted(c.start for c in chunks)
    assert all("move the box" in c.instructions for c in chunks)  # the video's instruction reaches each
    spans = [(c.start, min(c.end, N_FRAMES)) for c in chunks if c.start < N_FRAMES]
    EXPECTED[name](spans)
