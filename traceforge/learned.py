"""Shared pieces of the learned backends (VGGT camera, CoTracker3 tracking).

* Settings: :class:`~traceforge.backend_config.LearnedConfig` (re-exported here), built from
  environment variables by its ``from_env`` (``Config.learned`` holds the config-file values; the
  environment overrides them).
* Weights come only from a local file named by a setting; nothing is ever downloaded. A missing file
  raises :class:`MissingWeights`, naming the environment variable and where upstream publishes the
  checkpoint.
* Device and dtype choice (CUDA when available, else CPU with a warning; bf16 on Ampere+, fp16 on
  older GPUs, fp32 on CPU).
* One model per (kind, weights path, device) per process (:func:`cached_model`).

This module imports torch only inside functions, so ``import traceforge`` stays light.
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Any, Callable

from .backend_config import LearnedConfig  # noqa: F401 (its home is the config's; re-exported)
from .env import PREFIX as ENV_PREFIX  # noqa: F401 (re-exported)

log = logging.getLogger(__name__)

# Where upstream publishes the checkpoints (text only: TraceForge never fetches them).
UPSTREAM_WEIGHTS = {
    "vggt": "https://huggingface.co/facebook/VGGT-1B (file model.pt; commercial-use variant: "
            "https://huggingface.co/facebook/VGGT-1B-Commercial); code: https://github.com/facebookresearch/vggt",
    "cotracker": "https://huggingface.co/facebook/cotracker3 (files scaled_offline.pth / scaled_online.pth); "
                 "code: https://github.com/facebookresearch/co-tracker",
}


class MissingWeights(RuntimeError):
    """A learned backend's checkpoint is not configured or not on disk."""


def weights_path(value: str | None, env_var: str, kind: str) -> Path:
    """The checkpoint file named by a setting, or :class:`MissingWeights` saying how to provide it."""
    where = UPSTREAM_WEIGHTS.get(kind.lower().replace("cotracker3", "cotracker"), "the upstream project")
    if not value:
        raise MissingWeights(
            f"{kind} weights are not configured: set {env_var} to a local checkpoint file. "
            f"TraceForge never downloads weights; upstream publishes them at {where}.")
    p = Path(value).expanduser()
    if not p.is_file():
        raise MissingWeights(
            f"{kind} weights not found at {p} (from {env_var}). "
            f"TraceForge never downloads weights; upstream publishes them at {where}.")
    return p


def weights_problem(value: str | None, env_var: str, kind: str) -> str | None:
    """Why the weights are unusable (for ``unsuitable``), None when the file exists."""
    try:
        weights_path(value, env_var, kind)
    except MissingWeights as e:
        return str(e)
    return None


def choose_device(pref: str = "auto") -> str:
    import torch

    if pref == "auto":
        if torch.cuda.is_available():
            return "cuda"
        log.warning("no CUDA GPU: learned backends run on the CPU (slow)")
        return "cpu"
    if pref.startswith("cuda") and not torch.cuda.is_available():
        raise RuntimeError(f"TRACEFORGE_DEVICE={pref} but CUDA is not available")
    return pref


def choose_dtype(device: str, pref: str = "auto"):
    """Autocast dtype: bf16 on Ampere+ (as VGGT upstream does), fp16 on older GPUs, fp32 on CPU."""
    import torch

    if pref != "auto":
        return {"bfloat16": torch.bfloat16, "bf16": torch.bfloat16, "float16": torch.float16,
                "fp16": torch.float16, "float32": torch.float32, "fp32": torch.float32}[pref]
    if not str(device).startswith("cuda"):
        return torch.float32
    major, _ = torch.cuda.get_device_capability(torch.device(device))
    return torch.bfloat16 if major >= 8 else torch.float16


def autocast(device: str, dtype):
    """``torch.autocast`` for the device, disabled for fp32."""
    import torch

    kind = "cuda" if str(device).startswith("cuda") else "cpu"
    return torch.autocast(kind, dtype=dtype, enabled=dtype != torch.float32)


_MODELS: dict[tuple[str, str, str], Any] = {}


def cached_model(kind: str, path: Path | str, device: str, loader: Callable[[], Any]) -> Any:
    """The model for (kind, weights path, device), loaded once per process by ``loader()``."""
    key = (kind, str(Path(path).resolve()), str(device))
    if key not in _MODELS:
        log.info("loading %s weights from %s on %s", kind, path, device)
        _MODELS[key] = loader()
    return _MODELS[key]


def clear_model_cache() -> None:
    _MODELS.clear()


def load_state(path: Path):
    """A checkpoint's state dict from a local file (``.safetensors`` or a torch pickle), on the CPU."""
    import torch

    if str(path).endswith(".safetensors"):
        from safetensors.torch import load_file

        return load_file(str(path))
    state = torch.load(str(path), map_location="cpu", weights_only=True)
    if isinstance(state, dict) and "model" in state and isinstance(state["model"], dict):
        state = state["model"]
    return state


class ModelSlot:
    """A learned backend's model: injected (tests, callers), or loaded once per process on first use.

    ``weights`` is the configured checkpoint path, ``env_var`` the setting named in the error when it
    is missing, ``loader(path, device)`` builds the model.
    """

    def __init__(self, kind: str, label: str, env_var: str, weights: str | None, device_pref: str,
                 loader: Callable[[Path, str], Any], model: Any = None):
        self.kind, self.label, self.env_var = kind, label, env_var
        self.weights, self.device_pref, self.loader = weights, device_pref, loader
        self._model = model
        self._device: str | None = None

    def device(self) -> str:
        if self._device is None:
            if self._model is not None:
                try:
                    self._device = str(next(self._model.parameters()).device)
                except (AttributeError, StopIteration, TypeError):
                    self._device = "cpu"
            else:
                self._device = choose_device(self.device_pref)
        return self._device

    def check(self) -> None:
        """Raise :class:`MissingWeights` now (before a batch starts) when the checkpoint is unusable."""
        if self._model is None:
            weights_path(self.weights, self.env_var, self.label)

    def get(self) -> Any:
        if self._model is None:
            path = weights_path(self.weights, self.env_var, self.label)
            dev = self.device()
            self._model = cached_model(self.kind, path, dev, lambda: self.loader(path, dev))
        return self._model
