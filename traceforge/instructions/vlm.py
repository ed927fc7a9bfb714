"""A small client for OpenAI-compatible chat-completions APIs (vLLM, Ollama, llama.cpp server, hosted).

One request per chunk: the system prompt, then the three frames as base64 JPEG data URLs
(``image_url`` content parts) with a strict JSON schema as ``response_format``
(:mod:`traceforge.instructions.prompt`), sent with the ``openai`` SDK (extra ``vlm``, imported when
a request is made, so ``import traceforge`` stays light). Failures:

* timeouts, connection errors, HTTP 408, 409, 429 and 5xx are retried ``max_retries`` times by the
  SDK, with its exponential backoff (0.5 s doubling, at most 8 s, less up to 25 % jitter) or what
  the server's ``Retry-After`` says; other HTTP errors (400, 401, 404...) are not retried;
* an answer that is not valid (not JSON, a key missing, over a word limit, cut off at
  ``max_tokens``) is asked again ``invalid_retries`` times, telling the model what was wrong;
* after ``breaker_failures`` chunks in a row whose requests all failed to get through, the endpoint
  is skipped for ``breaker_cooldown_s`` (per process), so a dead server costs a batch seconds, not
  hours.

Every failure ends as a :class:`VLMError` with a one-line reason; the caller records it.
"""

from __future__ import annotations

import base64
import json
import logging
import os
import threading
import time
from dataclasses import dataclass
from typing import Any

from . import prompt

log = logging.getLogger(__name__)

ENV_BASE_URL = "TRACEFORGE_VLM_BASE_URL"
ENV_MODEL = "TRACEFORGE_VLM_MODEL"


class VLMError(Exception):
    """The model gave no valid instructions. ``kind``: "unreachable" (nothing got through), "http"
    (an error answer that retrying will not fix), "invalid" (answers that did not validate), "skipped"."""

    def __init__(self, reason: str, kind: str):
        super().__init__(reason)
        self.kind = kind


@dataclass(frozen=True)
class Endpoint:
    base_url: str
    model: str
    api_key: str | None = None

    @property
    def url(self) -> str:
        return self.base_url.rstrip("/") + "/chat/completions"


def _env(name: str) -> str | None:
    v = os.environ.get(name)
    return v.strip() if v and v.strip() else None


def resolve(cfg) -> tuple[Endpoint | None, str | None]:
    """(endpoint, None), or (None, why there is none) from the config, falling back to the environment."""
    base = cfg.base_url if cfg.base_url is not None else _env(ENV_BASE_URL)
    if cfg.base_url is not None and not cfg.base_url.strip():
        return None, 'instruction model turned off (instructions.base_url is "")'
    model = cfg.model if cfg.model else _env(ENV_MODEL)
    if not base:
        return None, (f"no instruction model configured (set {ENV_BASE_URL} and {ENV_MODEL}, or "
                      "instructions.base_url and instructions.model)")
    if not model:
        return None, ("no instruction model configured: a base URL is set but no model name "
                      f"({ENV_MODEL} or instructions.model)")
    base = base.strip()
    if base.rstrip("/").endswith("/chat/completions"):
        base = base.rstrip("/")[: -len("/chat/completions")]
    return Endpoint(base, model.strip(), _env(cfg.api_key_env) if cfg.api_key_env else None), None


def data_url(jpeg: bytes) -> str:
    return "data:image/jpeg;base64," + base64.b64encode(jpeg).decode("ascii")


# --- the per-process breaker -------------------------------------------------------------------

_breaker_lock = threading.Lock()
_breaker: dict[tuple[str, str], tuple[int, float]] = {}  # endpoint -> (chunks failed in a row, skip until)


def reset_breaker() -> None:
    with _breaker_lock:
        _breaker.clear()


def _breaker_check(ep: Endpoint, cfg) -> None:
    with _breaker_lock:
        n, until = _breaker.get((ep.base_url, ep.model), (0, 0.0))
    if cfg.breaker_failures > 0 and n >= cfg.breaker_failures and time.monotonic() < until:
        raise VLMError(f"skipped: the model at {ep.base_url} could not be reached for the last {n} chunks "
                       f"(tried again {until - time.monotonic():.0f} s from now)", "skipped")


def _breaker_record(ep: Endpoint, cfg, reached: bool) -> None:
    key = (ep.base_url, ep.model)
    with _breaker_lock:
        if reached:
            _breaker.pop(key, None)
            return
        n = _breaker.get(key, (0, 0.0))[0] + 1
        until = time.monotonic() + cfg.breaker_cooldown_s if n >= cfg.breaker_failures > 0 else 0.0
        _breaker[key] = (n, until)


# --- the client --------------------------------------------------------------------------------


def _snippet(text: str, n: int = 200) -> str:
    text = " ".join(text.split())
    return text if len(text) <= n else text[: n - 3] + "..."


def _content(body: Any) -> str:
    """The assistant message's text from a chat-completions response body; InvalidAnswer if absent."""
    try:
        choice = body["choices"][0]
        msg = choice["message"]
    except (KeyError, IndexError, TypeError):
        raise prompt.InvalidAnswer("the response is not a chat completion (no choices[0].message)") from None
    if choice.get("finish_reason") == "length":
        raise prompt.InvalidAnswer("the answer was cut off at max_tokens")
    content = msg.get("content")
    if isinstance(content, list):  # some servers answer with content parts
        content = "".join(p.get("text", "") for p in content if isinstance(p, dict))
    if not content and msg.get("refusal"):
        raise prompt.InvalidAnswer(f"the model refused: {_snippet(str(msg['refusal']))}")
    return content or ""


def _sdk():
    try:
        import openai
    except ImportError:
        from ..deps import hint

        raise VLMError(f"the instruction model needs the openai package: {hint('openai')} "
                       f"(or leave {ENV_BASE_URL} and instructions.base_url unset)", "setup") from None
    return openai


class VLMClient:
    """Asks one endpoint for a chunk's instructions."""

    def __init__(self, endpoint: Endpoint, cfg):
        self.ep = endpoint
        self.cfg = cfg
        self.requests = 0  # HTTP requests sent, retries included (counted as they leave)

    def body(self, messages: list[dict[str, Any]]) -> dict[str, Any]:
        body: dict[str, Any] = {"model": self.ep.model, "messages": messages,
                                "temperature": self.cfg.temperature, "max_tokens": self.cfg.max_tokens}
        fmt = prompt.response_format(self.cfg.response_format)
        if fmt is not None:
            body["response_format"] = fmt
        return body

    def _client(self, openai):
        def count(request) -> None:
            self.requests += 1

        http = openai.DefaultHttpxClient(event_hooks={"request": [count]}, follow_redirects=True)
        # No key: the SDK insists on one; a server without authentication ignores the bearer token.
        return openai.OpenAI(base_url=self.ep.base_url, api_key=self.ep.api_key or "none",
                             timeout=self.cfg.timeout_s, max_retries=self.cfg.max_retries, http_client=http)

    def chat(self, client, openai, messages: list[dict[str, Any]]) -> str:
        """One chat completion (the SDK retries what retrying can fix); the assistant's text."""
        c = self.cfg
        tries = f"after {c.max_retries + 1} attempt{'s' if c.max_retries else ''}"
        try:
            raw = client.chat.completions.with_raw_response.create(**self.body(messages))
        except openai.APITimeoutError:
            raise VLMError(f"no answer within {c.timeout_s:g} s ({tries})", "unreachable") from None
        except openai.APIConnectionError as e:
            why = _snippet(str(e.__cause__ or e) or type(e).__name__, 120)
            raise VLMError(f"cannot connect to {self.ep.base_url} ({why}) ({tries})", "unreachable") from None
        except openai.APIStatusError as e:
            r = e.response
            err = f"HTTP {r.status_code} from {self.ep.url}: {_snippet(r.text) if r.text else r.reason_phrase}"
            if r.status_code in (408, 409, 429) or r.status_code >= 500:
                raise VLMError(f"{err} ({tries})", "unreachable") from None
            raise VLMError(err, "http") from None
        text = raw.http_response.text
        try:
            body = json.loads(text)
        except ValueError:
            raise prompt.InvalidAnswer(f"the response body is not JSON: {_snippet(text, 80)}") from None
        return _content(body)

    def instructions(self, jpegs: list[bytes], human: list[str] | None = None) -> list[dict[str, str]]:
        """``[{"style", "text"}]`` for the three styles; raises :class:`VLMError`."""
        _breaker_check(self.ep, self.cfg)
        openai = _sdk()
        messages: list[dict[str, Any]] = [
            {"role": "system", "content": prompt.SYSTEM},
            {"role": "user", "content": prompt.user_content([data_url(j) for j in jpegs], human)},
        ]
        reached = False
        try:
            with self._client(openai) as client:
                for attempt in range(self.cfg.invalid_retries + 1):
                    content = None
                    try:
                        content = self.chat(client, openai, messages)
                        reached = True
                        return prompt.parse_answer(content)
                    except prompt.InvalidAnswer as e:
                        reached = True
                        problem = str(e)
                        log.info("instruction model: invalid answer (%s)", problem)
                        if attempt == self.cfg.invalid_retries:
                            raise VLMError(f"invalid answer after {attempt + 1} tr{'ies' if attempt else 'y'}: "
                                           f"{problem}", "invalid") from None
                        # Ask again in the same conversation: the rejected answer, then what was wrong.
                        said = [{"role": "assistant", "content": content}] if content else []
                        messages = messages[:2] + said + [{"role": "user", "content": prompt.retry_message(problem)}]
        except VLMError as e:
            if e.kind in ("http", "setup"):
                reached = True  # not the server's absence: the breaker is for endpoints that do not answer
            raise
        finally:
            _breaker_record(self.ep, self.cfg, reached)
        raise AssertionError("unreachable")  # pragma: no cover
