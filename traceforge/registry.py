"""Name -> backend registries.

A backend is a class in its own module that registers itself with ``@CAMERAS.register``,
``@TRACKERS.register`` or ``@CHUNKERS.register``. Backend modules must stay light at import (heavy packages are imported inside
their methods), so listing backends never loads torch or pycolmap. Packages ``traceforge.camera`` and
``traceforge.tracking`` (and ``traceforge.chunking.methods``) import every module they contain, so a new backend is one new module.
"""

from __future__ import annotations

import importlib
import pkgutil
import threading
from dataclasses import dataclass
from typing import Any, Callable, Generic, TypeVar

from .deps import available, hint

T = TypeVar("T")


class UnknownBackend(ValueError):
    pass


@dataclass
class Entry:
    name: str
    cls: type
    requires: tuple[str, ...]
    auto_priority: int | None  # lower is tried first by "auto"; None: never chosen by "auto"
    summary: str
    setting: str | None = None  # what else must be set before it runs, e.g. a weights variable

    def missing(self) -> list[str]:
        return [m for m in self.requires if not available(m)]

    def install_hint(self) -> str | None:
        miss = self.missing()
        if not miss:
            return None
        hint_ = "; ".join(sorted({hint(m) for m in miss}))
        return f"{hint_}; then set {self.setting}" if self.setting else hint_


class Registry(Generic[T]):
    def __init__(self, kind: str, package: str):
        self.kind = kind
        self._package = package
        self._entries: dict[str, Entry] = {}
        self._loaded = False
        self._loading = False
        # Two threads' first calls (a process tracking chunks in threads, a service's workers) must
        # not see a half-loaded registry: before, the second found none ("known: ").
        self._lock = threading.RLock()

    def register(
        self, name: str, *, requires: tuple[str, ...] = (), auto_priority: int | None = None,
        setting: str | None = None,
    ) -> Callable[[type], type]:
        """``setting``: what a user must set besides installing ``requires`` (named in every hint)."""

        def deco(cls: type) -> type:
            doc = (cls.__doc__ or "").strip().splitlines()
            self._entries[name] = Entry(name, cls, requires, auto_priority, doc[0] if doc else "", setting)
            cls.name = name
            return cls

        return deco

    def _load(self) -> None:
        if self._loaded:
            return
        with self._lock:
            if self._loaded or self._loading:  # loading: a backend module asked while being imported
                return
            self._loading = True
            try:
                pkg = importlib.import_module(self._package)
                for mod in pkgutil.iter_modules(pkg.__path__):
                    if not mod.name.startswith("_") and mod.name != "base":
                        importlib.import_module(f"{self._package}.{mod.name}")
                self._loaded = True
            finally:
                self._loading = False

    def entries(self) -> list[Entry]:
        self._load()
        return sorted(self._entries.values(), key=lambda e: (e.auto_priority is None, e.auto_priority or 0, e.name))

    def get(self, name: str) -> Entry:
        self._load()
        if name not in self._entries:
            raise UnknownBackend(
                f"unknown {self.kind} backend '{name}'; known: {', '.join(sorted(self._entries))}"
            )
        return self._entries[name]

    def create(self, name: str, *args: Any, **kwargs: Any) -> T:
        entry = self.get(name)
        hint_ = entry.install_hint()
        if hint_:
            from .deps import MissingDependency

            raise MissingDependency(f"{self.kind} backend '{name}' is unavailable: {hint_}")
        return entry.cls(*args, **kwargs)

    def auto_order(self) -> list[Entry]:
        return [e for e in self.entries() if e.auto_priority is not None and not e.missing()]


CAMERAS: Registry = Registry("camera", "traceforge.camera")
TRACKERS: Registry = Registry("tracker", "traceforge.tracking")
# A chunker's ``plan(info, first_pass)`` returns (chunks sorted by start, summary with "method");
# ``first_pass()`` is a fresh iteration over the source, for chunkers that look at every frame first.
CHUNKERS: Registry = Registry("chunker", "traceforge.chunking.methods")


def chunker_names() -> tuple[str, ...]:
    """The registered chunkers (``chunk.method``'s choices), sorted."""
    return tuple(e.name for e in CHUNKERS.entries())
