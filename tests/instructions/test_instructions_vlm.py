"""The instruction client against a stand-in chat-completions server (see vlm_standin.py)."""

from __future__ import annotations

import json
import socket
import time

import numpy as np
import pytest

from traceforge.config import InstructionConfig
from traceforge.instructions import write_instructions
from traceforge.instructions.prompt import SCHEMA, STYLES, InvalidAnswer, parse_answer
from traceforge.instructions.vlm import ENV_BASE_URL, ENV_MODEL, reset_breaker

from vlm_standin import GOOD, FakeVLMServer, Raw, Reply, Status, answer

KEY_ENV = "TRACEFORGE_VLM_API_KEY"


@pytest.fixture(autouse=True)
def clean_env(monkeypatch):
    for name in (ENV_BASE_URL, ENV_MODEL, KEY_ENV):
        monkeypatch.delenv(name, raising=False)
    reset_breaker()
    yield
    reset_breaker()


@pytest.fixture
def frames3():
    rng = np.random.default_rng(0)
    return [np.ascontiguousarray(rng.integers(0, 255, (240, 320, 3), dtype=np.uint8)) for _ in range(3)]


@pytest.fixture
def server(monkeypatch):
    with FakeVLMServer() as s:
        monkeypatch.setenv(KEY_ENV, s.api_key)
        yield s


def cfg_for(server, **kw) -> InstructionConfig:
    base = dict(base_url=server.url, model=server.model, timeout_s=5.0, max_retries=2)
    base.update(kw)
    return InstructionConfig(**base)


def styles(items):
    return [i["style"] for i in items]


def test_request_carries_three_jpegs_the_schema_the_model_and_the_key(server, frames3):
    items, info = write_instructions(frames3, ["push the box left"], cfg_for(server, image_max_side=160))
    assert server.problems == []
    assert styles(items) == ["imperative", "stepwise", "natural", "human"]
    assert [i["text"] for i in items] == [GOOD["imperative"], GOOD["stepwise"], GOOD["natural"], "push the box left"]
    assert info["instructions_model"] == "standin-vlm" and info["instructions_error"] is None
    (req,) = server.requests
    headers = {k.lower(): v for k, v in req.headers.items()}  # HTTP header names are case-insensitive
    assert headers["authorization"] == "Bearer sk-standin-key"
    body = req.body
    assert body["model"] == "standin-vlm"
    assert body["response_format"] == {"type": "json_schema",
                                       "json_schema": {"name": "chunk_instructions", "strict": True, "schema": SCHEMA}}
    assert set(SCHEMA["required"]) == set(STYLES) and SCHEMA["additionalProperties"] is False
    imgs = server.images()
    assert len(imgs) == 3 and all(im.shape == (120, 160, 3) for im in imgs)  # shrunk to image_max_side
    # the images are the frames, in order (JPEG-close to the shrunk originals)
    import cv2

    for im, f in zip(imgs, frames3):
        small = cv2.resize(f, (160, 120), interpolation=cv2.INTER_AREA).astype(float)
        others = [cv2.resize(g, (160, 120), interpolation=cv2.INTER_AREA).astype(float) for g in frames3 if g is not f]
        err = np.abs(im - small).mean()
        assert all(err < np.abs(im - o).mean() for o in others)
    user = body["messages"][1]["content"]
    assert [p["type"] for p in user] == ["text", "image_url"] * 3 + ["text"]
    assert "push the box left" in user[-1]["text"]  # the human instruction as a hint


def test_configuration_from_the_environment(server, frames3, monkeypatch):
    monkeypatch.setenv(ENV_BASE_URL, server.url)
    monkeypatch.setenv(ENV_MODEL, server.model)
    items, info = write_instructions(frames3, [], InstructionConfig())
    assert server.problems == [] and styles(items) == list(STYLES)
    assert info["instructions_model"] == server.model


def test_no_model_configured_keeps_only_the_human_instruction(frames3, monkeypatch):
    items, info = write_instructions(frames3, ["stack the blocks"], InstructionConfig())
    assert items == [{"style": "human", "text": "stack the blocks"}]
    assert info["instructions_model"] is None and info["instructions_error"] is None
    assert "no instruction model configured" in info["instructions_note"]
    items, info = write_instructions(frames3, [], InstructionConfig())
    assert items == [] and info["instructions_model"] is None
    # base_url "" turns the model off even when the environment names one
    monkeypatch.setenv(ENV_BASE_URL, "http://127.0.0.1:9/v1")
    monkeypatch.setenv(ENV_MODEL, "m")
    items, info = write_instructions(frames3, [], InstructionConfig(base_url=""))
    assert items == [] and info["instructions_model"] is None and "turned off" in info["instructions_note"]
    # a URL without a model name is not a configured model
    monkeypatch.delenv(ENV_MODEL)
    items, info = write_instructions(frames3, [], InstructionConfig())
    assert info["instructions_model"] is None and "no model name" in info["instructions_note"]


def test_malformed_json_is_asked_again_once(server, frames3):
    server.script.extend([Reply('{"imperative": "Push the box", '), Reply(answer())])
    items, info = write_instructions(frames3, [], cfg_for(server))
    assert server.problems == [] and styles(items) == list(STYLES) and info["instructions_error"] is None
    assert len(server.requests) == 2
    again = server.requests[1].body["messages"]
    assert again[-2] == {"role": "assistant", "content": '{"imperative": "Push the box", '}
    assert again[-1]["role"] == "user" and "not valid JSON" in again[-1]["content"]


def test_malformed_twice_is_recorded_and_the_human_one_kept(server, frames3):
    server.default = Reply("Sure! The person pushes the box.")
    items, info = write_instructions(frames3, ["push it"], cfg_for(server))
    assert items == [{"style": "human", "text": "push it"}]
    assert info["instructions_model"] == server.model
    assert "invalid answer after 2 tries" in info["instructions_error"] and "JSON" in info["instructions_error"]
    assert len(server.requests) == 2


def test_over_long_answers_are_rejected_not_truncated(server, frames3):
    long = dict(GOOD, imperative="Carefully push the small brown box all the way to left")  # 11 words
    server.script.extend([Reply(answer(long)), Reply(answer())])
    items, info = write_instructions(frames3, [], cfg_for(server))
    assert [i["text"] for i in items] == [GOOD[k] for k in STYLES]
    assert "imperative has 11 words (at most 10)" in server.requests[1].body["messages"][-1]["content"]
    server.requests.clear()
    server.default = Reply(answer(long))
    items, info = write_instructions(frames3, [], cfg_for(server))
    assert items == [] and "imperative has 11 words" in info["instructions_error"]
    assert len(server.requests) == 2


def test_missing_keys_empty_texts_and_cut_off_answers_are_invalid(server, frames3):
    server.default = Reply(answer({"imperative": "Push the box.", "natural": "Push it please."}))
    _, info = write_instructions(frames3, [], cfg_for(server))
    assert "missing key(s) stepwise" in info["instructions_error"]
    server.default = Reply(answer(dict(GOOD, natural="   ")))
    _, info = write_instructions(frames3, [], cfg_for(server))
    assert "natural is empty" in info["instructions_error"]
    server.default = Reply(answer(), finish_reason="length")
    _, info = write_instructions(frames3, [], cfg_for(server))
    assert "cut off at max_tokens" in info["instructions_error"]
    server.default = Raw("<html>gateway</html>")
    _, info = write_instructions(frames3, [], cfg_for(server))
    assert "not JSON" in info["instructions_error"]
    assert server.problems == []


def test_429_then_success_honours_retry_after(server, frames3):
    server.script.extend([Status(429, headers={"Retry-After": "1"}), Reply(answer())])
    items, info = write_instructions(frames3, [], cfg_for(server))
    assert styles(items) == list(STYLES) and info["instructions_error"] is None
    assert len(server.requests) == 2
    gap = server.requests[1].time - server.requests[0].time
    assert 0.95 <= gap < 1.4, gap  # waited what the server asked, not the SDK's 0.5 s backoff


def test_5xx_are_retried_with_backoff_then_given_up(server, frames3):
    server.script.extend([Status(500), Status(503), Reply(answer())])
    items, info = write_instructions(frames3, [], cfg_for(server))
    assert styles(items) == list(STYLES) and len(server.requests) == 3
    t = [r.time for r in server.requests]
    # the SDK's backoff: 0.5 s, then twice that, each less up to 25 % jitter
    assert 0.37 <= t[1] - t[0] < 0.65 and 0.74 <= t[2] - t[1] < 1.15, t
    server.requests.clear()
    server.default = Status(502, body="bad gateway")
    items, info = write_instructions(frames3, ["keep me"], cfg_for(server, max_retries=2))
    assert items == [{"style": "human", "text": "keep me"}]
    assert "HTTP 502" in info["instructions_error"] and "after 3 attempts" in info["instructions_error"]
    assert len(server.requests) == 3


def test_client_errors_are_not_retried(server, frames3):
    server.default = Status(400, body='{"error": {"message": "json_schema is not supported"}}')
    _, info = write_instructions(frames3, [], cfg_for(server))
    assert len(server.requests) == 1
    assert "HTTP 400" in info["instructions_error"] and "json_schema is not supported" in info["instructions_error"]


def test_wrong_key_is_refused_by_the_server(server, frames3, monkeypatch):
    monkeypatch.setenv(KEY_ENV, "sk-wrong")
    _, info = write_instructions(frames3, [], cfg_for(server))
    assert "HTTP 400" in info["instructions_error"] and "authorization" in info["instructions_error"]
    server.problems.clear()


def test_timeouts(server, frames3):
    server.default = Reply(answer(), delay_s=1.5)
    t0 = time.monotonic()
    items, info = write_instructions(frames3, [], cfg_for(server, timeout_s=0.3, max_retries=1))
    elapsed = time.monotonic() - t0
    assert items == [] and "no answer within 0.3 s" in info["instructions_error"]
    assert "after 2 attempts" in info["instructions_error"] and len(server.requests) == 2
    assert elapsed < 1.4, elapsed


def test_unreachable_model_trips_the_breaker(frames3):
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()  # nothing listens there now
    cfg = InstructionConfig(base_url=f"http://127.0.0.1:{port}/v1", model="m", max_retries=1,
                            breaker_failures=2, breaker_cooldown_s=60)
    for _ in range(2):
        _, info = write_instructions(frames3, [], cfg)
        assert "cannot connect" in info["instructions_error"] and info["instructions_requests"] == 2
    _, info = write_instructions(frames3, ["kept"], cfg)
    assert info["instructions_error"].startswith("skipped:") and info["instructions_requests"] == 0


def test_parse_answer_strips_whitespace_and_accepts_fenced_json():
    got = parse_answer('```json\n{"imperative": "  Push   the box. ", "stepwise": "a b", "natural": "c\\nd"}\n```')
    assert got == [{"style": "imperative", "text": "Push the box."}, {"style": "stepwise", "text": "a b"},
                   {"style": "natural", "text": "c d"}]
    with pytest.raises(InvalidAnswer, match="expected a JSON object"):
        parse_answer(json.dumps(["a"]))
    with pytest.raises(InvalidAnswer, match="stepwise is not a string"):
        parse_answer(json.dumps(dict(GOOD, stepwise=3)))
    words = " ".join(["w"] * 20)
    assert parse_answer(json.dumps(dict(GOOD, stepwise=words)))[1]["text"] == words  # the limit itself is fine
    with pytest.raises(InvalidAnswer, match="stepwise has 21 words"):
        parse_answer(json.dumps(dict(GOOD, stepwise=words + " w")))


def test_without_the_openai_package_the_error_names_the_extra_and_the_setting(server, frames3, monkeypatch):
    monkeypatch.setitem(__import__("sys").modules, "openai", None)  # as if not installed: import fails
    items, info = write_instructions(frames3, ["keep me"], cfg_for(server))
    assert items == [{"style": "human", "text": "keep me"}] and server.requests == []
    err = info["instructions_error"]
    assert "pip install 'traceforge[vlm]'" in err and ENV_BASE_URL in err and "\n" not in err
