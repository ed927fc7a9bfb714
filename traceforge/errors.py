"""Which errors are a user's set-up, not a bug: shown as one line that says what to do, no traceback.

A missing optional package or weights file, a bad config value and an unknown backend name are
expected: the message names what to install and which setting or variable to set. Anything else is
unexpected and keeps its traceback.
"""

from __future__ import annotations

from .config import ConfigError
from .deps import MissingDependency
from .fs import StorageError
from .learned import MissingWeights
from .registry import UnknownBackend

SETUP_ERRORS: tuple[type[BaseException], ...] = (ConfigError, MissingDependency, MissingWeights, UnknownBackend,
                                                 StorageError)


def is_setup_error(e: BaseException) -> bool:
    return isinstance(e, SETUP_ERRORS)
