"""Typed value checks shared by the config file, ``--set``, the environment and the job options: each
bad value is one :class:`ConfigError` that names its key. A leaf module (it imports nothing of
TraceForge), so every settings module can use it without an import cycle."""

from __future__ import annotations

import math
import types
import typing
from typing import Any, Literal


class ConfigError(ValueError):
    """A config file or value is invalid."""


def _check_choice(value: Any, choices: tuple, where: str) -> None:
    if value not in choices:
        raise ConfigError(f"{where}: expected one of {', '.join(map(repr, choices))}, got {value!r}")


def check_value(hint: Any, value: Any, where: str) -> Any:
    """``value`` checked against a field's annotation (int, float, bool, str, Literal, ``X | None``);
    returns it (an int given for a float becomes a float). Raises :class:`ConfigError`."""
    origin = typing.get_origin(hint)
    if origin is typing.Union or origin is types.UnionType:
        options = typing.get_args(hint)
        if value is None and type(None) in options:
            return None
        problems = []
        for option in options:
            if option is type(None):
                continue
            try:
                return check_value(option, value, where)
            except ConfigError as e:
                problems.append(str(e))
        raise ConfigError(problems[0] if len(problems) == 1 else f"{where}: got {value!r}, which fits none of "
                          f"{' | '.join(getattr(o, '__name__', str(o)) for o in options)}")
    if origin is Literal:
        _check_choice(value, typing.get_args(hint), where)
        return value
    if hint is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{where}: expected true or false, got {value!r}")
        return value
    if hint is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{where}: expected an integer, got {value!r}")
        return value
    if hint is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            raise ConfigError(f"{where}: expected a finite number, got {value!r}")
        return float(value)
    if hint is str:
        if not isinstance(value, str):
            raise ConfigError(f"{where}: expected a string, got {value!r}")
        return value
    raise TypeError(f"{where}: config fields of type {hint!r} are not supported")  # a bug in Config itself
