"""The registry of input readers: a reader is one module that registers itself here.

``open_source`` asks the readers' ``detect`` in ``order`` (lower first) and opens with the first
that claims the path; ``discover`` learns from the same entries which file extensions are inputs
and which folders are inputs in their own right. A new input format is one module (with
``register(Reader(...))`` at its end) plus its test; nothing else changes.
"""

from __future__ import annotations

import importlib
import pkgutil
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal


@dataclass(frozen=True)
class Reader:
    kind: str
    """Name recorded as ``info.kind`` ("video", "tum"...)."""
    detect: Callable[[Path], bool]
    """Whether this reader can open ``path``."""
    open: Callable[..., Any]
    """``open(path, color_topic=None, depth_topic=None)`` -> a source; ignores what it does not use."""
    order: int
    """Detection order, lower first: a more specific reader must come before a general one (a TUM
    folder also looks like a folder of images)."""
    file_exts: frozenset[str] = field(default_factory=frozenset)
    """Extensions (lower case, with the dot) of file inputs, for walking folders."""
    folder: Literal["whole", "leaf"] | None = None
    """For folder inputs: "whole" claims a folder before looking inside it (never descended into);
    "leaf" claims it only when nothing below it is an input."""
    what: str = ""
    """What it reads, for the error on an input no reader takes ("a TUM RGB-D folder with ...")."""


_READERS: dict[str, Reader] = {}
_loaded = False


def register(reader: Reader) -> Reader:
    _READERS[reader.kind] = reader
    return reader


def readers() -> list[Reader]:
    """Every registered reader, in detection order (importing the reader modules on first use)."""
    global _loaded
    if not _loaded:
        _loaded = True
        # The modules beside this one (not ``traceforge.io.__path__``: the package imports this module).
        for mod in pkgutil.iter_modules([str(Path(__file__).parent)]):
            if not mod.name.startswith("_"):
                importlib.import_module(f"traceforge.io.{mod.name}")
    return sorted(_READERS.values(), key=lambda r: (r.order, r.kind))


def expected() -> str:
    """What ``traceforge process`` takes, reader by reader (for the "not a supported input" error)."""
    return ", ".join(r.what or f"a {r.kind} input" for r in readers())


def file_exts() -> frozenset[str]:
    return frozenset().union(*(r.file_exts for r in readers()))
