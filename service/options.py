"""The ``options`` form field of ``POST /v1/jobs``: parsed (JSON, depth, no NaN) and validated with
the contract's models (:mod:`traceforge.schema_options`), unknown fields rejected."""

from __future__ import annotations

import json
from typing import Any

from pydantic import ValidationError

# The models live in the contract's light module; re-exported here for the API's callers.
from traceforge.schema_options import DepthCamera, Intrinsics, JobOptions, Segment  # noqa: F401
from traceforge.workers.text import CONTROL_RE


class OptionsError(ValueError):
    """Invalid ``options``; ``errors`` is a JSON-serialisable list like FastAPI's 422 body."""

    def __init__(self, errors: list[dict[str, Any]]):
        self.errors = errors
        super().__init__("; ".join(f"{'.'.join(map(str, e['loc']))}: {e['msg']}" for e in errors))


MAX_DEPTH = 16  # the deepest valid options (segments, matrices, config sections) are 4 levels


def _no_constant(name: str) -> Any:
    raise ValueError(f"{name} is not a JSON number")


def _depth_over(data: Any, limit: int) -> bool:
    """Whether ``data`` nests deeper than ``limit`` (iterative: a hostile body cannot exhaust the stack)."""
    stack = [(data, 1)]
    while stack:
        node, depth = stack.pop()
        if isinstance(node, (dict, list)):
            if depth > limit:
                return True
            stack.extend((v, depth + 1) for v in (node.values() if isinstance(node, dict) else node))
    return False


def _control_character(data: Any) -> tuple[list, str] | None:
    """The location and character of the first control character in a string (or key) of ``data``.

    Such a character is never meaningful in a topic, a backend name or an instruction, and it follows
    the value into error messages and the store (PostgreSQL refuses NUL)."""
    stack: list[tuple[Any, list]] = [(data, [])]
    while stack:
        node, loc = stack.pop()
        if isinstance(node, str):
            m = CONTROL_RE.search(node)
            if m:
                return loc, m.group()
        elif isinstance(node, dict):
            stack.extend((k, [*loc, k]) for k in node)
            stack.extend((v, [*loc, k]) for k, v in node.items())
        elif isinstance(node, list):
            stack.extend((v, [*loc, i]) for i, v in enumerate(node))
    return None


def parse_options(raw: bytes | None) -> JobOptions:
    """Parse the ``options`` field (JSON object); raises :class:`OptionsError`."""
    if raw is None or not raw.strip():
        return JobOptions()
    try:
        # NaN and Infinity are not JSON: they would be stored, then break every later JSON answer.
        data = json.loads(raw, parse_constant=_no_constant)
    except (ValueError, UnicodeDecodeError) as e:  # JSONDecodeError is a ValueError
        raise OptionsError([{"loc": ["options"], "msg": f"not valid JSON: {e}", "type": "json_invalid"}]) from e
    except RecursionError as e:
        raise OptionsError([{"loc": ["options"], "msg": "nested too deeply", "type": "too_deep"}]) from e
    if _depth_over(data, MAX_DEPTH):
        raise OptionsError([{"loc": ["options"], "msg": f"nested deeper than {MAX_DEPTH} levels",
                             "type": "too_deep"}])
    if not isinstance(data, dict):
        raise OptionsError([{"loc": ["options"], "msg": "must be a JSON object", "type": "object_type"}])
    bad = _control_character(data)
    if bad is not None:
        loc, ch = bad
        raise OptionsError([{"loc": ["options", *loc], "msg": f"contains the control character U+{ord(ch):04X}; "
                             "options' text must be printable", "type": "control_character"}])
    try:
        return JobOptions.model_validate(data)
    except ValidationError as e:
        raise OptionsError([{"loc": ["options", *err["loc"]], "msg": err["msg"], "type": err["type"]}
                            for err in e.errors()]) from e
