"""Language instructions for each chunk.

A vision-language model, reached over an OpenAI-compatible chat-completions API, sees the chunk's
start, middle and end frames and answers three instructions as JSON: ``imperative`` (at most 10
words), ``stepwise`` (at most 20) and ``natural`` (at most 15); see :mod:`.prompt`. Human-written
instructions (a sidecar segment's or the video's) are kept verbatim as style ``human``.

Which model: ``InstructionConfig.base_url`` / ``model``, else the environment variables
``TRACEFORGE_VLM_BASE_URL`` (e.g. ``http://host:8000/v1``) and ``TRACEFORGE_VLM_MODEL``; the key is
read from the variable named by ``api_key_env`` (``TRACEFORGE_VLM_API_KEY``) and sent as a bearer
token. Without a model the chunk keeps only its human instructions and says so in its metadata:
nothing is ever made up from templates.

A chunk whose model call fails keeps everything else: the reason is in ``instructions_error``
(over-long or malformed answers are rejected and asked again once, then recorded as a failure).
"""

from __future__ import annotations

import logging
from typing import Any

import numpy as np

from ..store import jpeg_bytes
from .prompt import STYLES
from .vlm import Endpoint, VLMClient, VLMError, resolve

log = logging.getLogger(__name__)

__all__ = ["STYLES", "Endpoint", "VLMClient", "VLMError", "resolve", "write_instructions"]


def write_instructions(frames3: list[np.ndarray], human: list[str], cfg) -> tuple[list[dict[str, str]], dict[str, Any]]:
    """Instructions of one chunk from its start, middle and end frames (RGB uint8).

    ``cfg`` is an :class:`~traceforge.config.InstructionConfig` (or a whole ``Config``). Returns
    ``([{"style", "text"}, ...], info)``: the model's three styles (when it answered validly), then one
    ``human`` entry per human instruction; ``info`` holds ``instructions_model`` (the model's name, or
    None when none is configured), ``instructions_error`` (None, or why the model gave nothing) and,
    without a model, ``instructions_note``. Never raises for a model failure.
    """
    cfg = getattr(cfg, "instructions", cfg)
    human_items = [{"style": "human", "text": t} for t in human if t and t.strip()]
    ep, why_none = resolve(cfg)
    if ep is None:
        return human_items, {"instructions_model": None, "instructions_error": None, "instructions_note": why_none}
    info: dict[str, Any] = {"instructions_model": ep.model, "instructions_error": None}
    client = VLMClient(ep, cfg)
    try:
        if len(frames3) != 3:
            raise VLMError(f"expected 3 frames (start, middle, end), got {len(frames3)}", "invalid")
        jpegs = [jpeg_bytes(f, cfg.jpeg_quality, cfg.image_max_side) for f in frames3]
        model_items = client.instructions(jpegs, [h["text"] for h in human_items] if cfg.human_hint else None)
    except VLMError as e:
        log.warning("instructions: %s", e)
        info["instructions_error"] = str(e)
        model_items = []
    except Exception as e:  # noqa: BLE001 - a chunk's instructions must never fail the video
        log.exception("instructions: unexpected failure")
        info["instructions_error"] = f"{type(e).__name__}: {e}"
        model_items = []
    info["instructions_requests"] = client.requests
    return model_items + human_items, info
