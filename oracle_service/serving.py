"""What uvicorn lacks for a service facing careless or hostile clients: a header deadline.

uvicorn closes a connection idle between requests after ``timeout_keep_alive``, but one that
never sends a byte, or sends half a request head and stops, is held forever (each byte it
receives cancels the keep-alive timer). :func:`header_deadline_protocol` wraps uvicorn's HTTP
protocol so that a request's head (request line and headers) must be complete within
``ORACLE_HEADER_TIMEOUT`` seconds of the connection opening or of the request's first byte;
otherwise the connection is closed, logged in one line.
"""

from __future__ import annotations

import asyncio
import logging
from typing import Any

from uvicorn.protocols.http.auto import AutoHTTPProtocol

log = logging.getLogger(__name__)


def header_deadline_protocol(timeout: float, base: type[Any] = AutoHTTPProtocol) -> type[Any]:
    """uvicorn's HTTP protocol class (``base``: httptools' when installed, else h11's) with a
    ``timeout`` [s] on every request head."""

    class HeaderDeadlineProtocol(base):
        _head_timer: asyncio.TimerHandle | None = None

        def connection_made(self, transport: Any) -> None:
            super().connection_made(transport)
            self._arm()

        def data_received(self, data: bytes) -> None:
            before = self.cycle
            if self._head_timer is None and (before is None or before.response_complete):
                self._arm()  # the first bytes of a new request
            super().data_received(data)
            if self.cycle is not before:  # its head is complete: a new request cycle began
                self._disarm()

        def connection_lost(self, exc: Exception | None) -> None:
            self._disarm()
            super().connection_lost(exc)

        def _arm(self) -> None:
            self._head_timer = self.loop.call_later(timeout, self._head_late)

        def _disarm(self) -> None:
            if self._head_timer is not None:
                self._head_timer.cancel()
                self._head_timer = None

        def _head_late(self) -> None:
            self._head_timer = None
            client = f"{self.client[0]}:{self.client[1]}" if self.client else "a client"
            log.info(
                "closed the connection of %s: no complete request head in %gs", client, timeout
            )
            self.transport.close()

    return HeaderDeadlineProtocol
