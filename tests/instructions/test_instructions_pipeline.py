"""End to end: process_input with the stand-in model configured writes the instructions per chunk."""

from __future__ import annotations

import json

import cv2
import pytest

from traceforge.config import Config
from traceforge.instructions.vlm import reset_breaker
from traceforge.pipeline import process_input
from traceforge.synthetic.writers import write_video

from vlm_standin import GOOD, FakeVLMServer, Status


@pytest.fixture(autouse=True)
def clean(monkeypatch):
    for name in ("TRACEFORGE_VLM_BASE_URL", "TRACEFORGE_VLM_MODEL"):
        monkeypatch.delenv(name, raising=False)
    reset_breaker()
    yield
    reset_breaker()


@pytest.fixture
def video(scene, tmp_path):
    seq = scene(width=320, height=240, n_frames=64, camera="static", object_motion=[(6, 24), (36, 56)], seed=4)
    write_video(tmp_path / "clip.mp4", seq.rgb, seq.fps)
    return tmp_path / "clip.mp4"


def test_instructions_from_the_model_and_the_sidecar(video, tmp_path, monkeypatch):
    (tmp_path / "clip.json").write_text(json.dumps({"segments": [
        {"frames": [4, 28], "instruction": "push the box to the right"},
        {"frames": [34, 60], "instruction": "push it back"}]}))
    out = tmp_path / "out"
    with FakeVLMServer() as server:
        monkeypatch.setenv("TRACEFORGE_VLM_API_KEY", server.api_key)
        cfg = Config()
        cfg.instructions.base_url = server.url
        cfg.instructions.model = server.model
        m = process_input(video, out, "clip", cfg)
    assert server.problems == [] and len(server.requests) == 2
    assert m["status"] == "done" and m["n_chunks"] == 2
    for c, human in zip(m["chunks"], ["push the box to the right", "push it back"]):
        key = c["triplets"][0]  # the chunk's extras are fields of its first triplet
        meta = json.loads((out / "clip" / f"{key}.json").read_text())
        for other in c["triplets"][1:]:  # one model call per chunk (2 requests): every triplet shares it
            assert json.loads((out / "clip" / f"{other}.json").read_text())["instructions"] == meta["instructions"]
        assert meta["instructions"] == [
            {"style": "imperative", "text": GOOD["imperative"]}, {"style": "stepwise", "text": GOOD["stepwise"]},
            {"style": "natural", "text": GOOD["natural"]}, {"style": "human", "text": human}]
        assert meta["instructions_model"] == server.model and meta["instructions_error"] is None
        for name in ("start", "mid", "end"):
            assert cv2.imread(str(out / "clip" / f"{key}.{name}.jpg")) is not None
    # what the model saw is the chunk's start, middle and end frames
    sent = [im.astype(float) for im in server.images(0)]
    disk = [cv2.cvtColor(cv2.imread(str(out / "clip" / f"{m['chunks'][0]['triplets'][0]}.{n}.jpg")), cv2.COLOR_BGR2RGB).astype(float)
            for n in ("start", "mid", "end")]
    for i, im in enumerate(sent):  # each sent frame is nearest to its own (both are JPEGs of it)
        err = [abs(im - d).mean() for d in disk]
        assert err[i] < 6.0 and err[i] == min(err), err
    assert "push the box to the right" in server.requests[0].body["messages"][1]["content"][-1]["text"]


def test_a_failing_model_never_fails_the_video(video, tmp_path):
    out = tmp_path / "out"
    with FakeVLMServer(api_key=None, default=Status(503, body="overloaded")) as server:
        cfg = Config()
        cfg.instructions.base_url = server.url
        cfg.instructions.model = server.model
        cfg.instructions.max_retries = 1
        m = process_input(video, out, "clip", cfg)  # event chunks, no human instruction
    assert m["status"] == "done" and m["n_chunks"] == 2
    for c in m["triplets"]:
        meta = json.loads((out / "clip" / f"{c['key']}.json").read_text())
        assert meta["instructions"] == [] and meta["instructions_model"] == server.model
        assert "HTTP 503" in meta["instructions_error"] and meta["mode"] == "2d"
        assert (out / "clip" / f"{c['key']}.trace.npy").exists()
