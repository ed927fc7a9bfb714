"""Text that goes into the job store: control characters escaped.

PostgreSQL refuses a NUL byte in a text column ("text fields cannot contain NUL"), and a lone
surrogate cannot be encoded as UTF-8 at all; either would turn the write of a job's error into an
exception. Other control characters (newlines, escape sequences) would break the one-line messages
a person reads in the API and the logs. So what a job's user can put into a message is escaped.
"""

from __future__ import annotations

import re

# C0 and C1 control characters, DEL, and lone surrogates (from undecodable bytes).
CONTROL_RE = re.compile("[\x00-\x1f\x7f-\x9f\ud800-\udfff]")


def _escape(m: re.Match) -> str:
    code = ord(m.group())
    return f"\\x{code:02x}" if code < 0x100 else f"\\u{code:04x}"


def printable(text: str | None) -> str | None:
    """``text`` with every control character and lone surrogate written as ``\\xNN`` / ``\\uNNNN``."""
    return text if text is None else CONTROL_RE.sub(_escape, text)
