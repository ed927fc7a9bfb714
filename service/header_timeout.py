"""A deadline for a request's headers, which uvicorn does not have.

uvicorn closes a kept-alive connection that stays silent for ``timeout_keep_alive`` after a response,
but a new connection that sends nothing, or one header byte every few seconds, stays open for ever:
each holds a file descriptor and a little memory, and a few hundred of them exhaust the process.
:func:`header_timeout_protocol` makes uvicorn's h11 protocol close a connection whose request line
and headers have not all arrived within a deadline, counted from the connection's start (or from the
end of the previous response), however slowly the bytes trickle in. The body is not covered: the
upload route has its own idle limit (``--upload-idle-s``).
"""

from __future__ import annotations

import asyncio
import logging

import h11
from uvicorn.protocols.http.h11_impl import H11Protocol

log = logging.getLogger(__name__)


class _HeaderDeadlineH11(H11Protocol):
    header_timeout_s: float = 10.0
    _header_deadline: asyncio.TimerHandle | None = None

    def connection_made(self, transport: asyncio.Transport) -> None:  # type: ignore[override]
        super().connection_made(transport)
        self._arm()

    def connection_lost(self, exc: Exception | None) -> None:
        self._disarm()
        super().connection_lost(exc)

    def handle_events(self) -> None:
        super().handle_events()
        if self.conn.their_state is not h11.IDLE:  # the request's headers are complete
            self._disarm()

    def on_response_complete(self) -> None:
        super().on_response_complete()
        # Waiting for the next request on a kept-alive connection: its headers get a deadline too.
        if not self.transport.is_closing() and self.conn.their_state is h11.IDLE:
            self._arm()

    def _arm(self) -> None:
        self._disarm()
        self._header_deadline = self.loop.call_later(self.header_timeout_s, self._expired)

    def _disarm(self) -> None:
        if self._header_deadline is not None:
            self._header_deadline.cancel()
            self._header_deadline = None

    def _expired(self) -> None:
        self._header_deadline = None
        if self.transport.is_closing() or self.conn.their_state is not h11.IDLE:
            return
        log.debug("closing a connection from %s: no complete request headers within %g s", self.client,
                  self.header_timeout_s)
        self.transport.close()


def header_timeout_protocol(timeout_s: float) -> type[H11Protocol]:
    """uvicorn's h11 protocol class with a ``timeout_s`` deadline on each request's headers (for
    ``uvicorn.Config(http=...)``)."""
    return type("HeaderDeadlineH11", (_HeaderDeadlineH11,), {"header_timeout_s": float(timeout_s)})
