"""Settings from ``TRACEFORGE_*`` environment variables: one parser for the library, the workers and
the API, so a bad value fails the same way everywhere, with a :class:`~traceforge.checks.ConfigError`
that names the variable and what it should hold."""

from __future__ import annotations

import math
import os
from collections.abc import Mapping
from typing import Any

from .checks import ConfigError

PREFIX = "TRACEFORGE_"
_TRUE, _FALSE = ("1", "true", "yes", "on"), ("0", "false", "no", "off")


def env_value(name: str, kind: type, default: Any = None, environ: Mapping[str, str] | None = None) -> Any:
    """``$name`` as ``kind`` (bool, int, float or str); ``default`` when unset or empty."""
    if not name.startswith(PREFIX):
        raise ValueError(f"{name}: TraceForge's variables start with {PREFIX}")
    raw = (os.environ if environ is None else environ).get(name)
    if raw is None or not raw.strip():
        return default
    raw = raw.strip()
    if kind is bool:
        if raw.lower() in _TRUE + _FALSE:
            return raw.lower() in _TRUE
        raise ConfigError(f"environment variable {name}={raw!r}: expected one of {', '.join(_TRUE + _FALSE)}")
    if kind in (int, float):
        try:
            value = kind(raw)
        except ValueError:
            raise ConfigError(f"environment variable {name}={raw!r}: expected "
                              f"{'an integer' if kind is int else 'a number'}") from None
        if kind is float and not math.isfinite(value):
            raise ConfigError(f"environment variable {name}={raw!r}: expected a finite number")
        return value
    return raw
