"""What uvicorn lacks for a service facing careless or hostile clients: limits on each
connection's request head, and on the number of connections.

:func:`guarded_protocol` wraps uvicorn's HTTP protocol (httptools' when installed, else h11's):

- **a header deadline**: a request's head (request line and headers) must be complete within
  ``header_timeout`` seconds of the connection opening or of the request's first byte, else
  the connection is closed (uvicorn's keep-alive timer only covers a connection idle between
  requests, and each byte received cancels it);
- **a header size**: a head over ``max_header_bytes`` is answered 431 and the connection
  closed, before any route, key check or body read. The parser is fed at most that many bytes
  of a head, so an oversize head is never held whole (httptools keeps a header of any size;
  h11 stops at its own ``max_incomplete_event_size``, set above ours by :func:`uvicorn_options`);
- **a bound on open connections**: a connection that would be one over ``max_connections``
  closes the connection that has waited longest on its client (idle between requests, or still
  sending its head or body), so that slow clients cannot hold every descriptor while others
  wait; when every connection has a request in progress the newcomer is answered 503 and
  closed. :func:`fit_descriptors` keeps the bound below the process's ``RLIMIT_NOFILE``.

The body deadline is the middleware's (:mod:`oracle_service.http.middleware`), where bodies are
read: it answers 408. uvicorn's ``limit_concurrency`` is not used: it counts the connection of
the request it judges (at its bound every request is refused), and only once a head is complete,
after a slow client has held its descriptor as long as it liked.
"""

from __future__ import annotations

import asyncio
import json
import logging
import resource
from dataclasses import dataclass
from typing import Any

import h11
from uvicorn.protocols.http.auto import AutoHTTPProtocol
from uvicorn.protocols.http.h11_impl import H11Protocol

log = logging.getLogger(__name__)

LINGER_S = 1.0  # [s] after a 431, the client's bytes are read and dropped this long before close
TALLY_S = 10.0  # [s] evictions and refusals at the connection bound are logged once per this
#: Descriptors kept beside the connections for files, the answer cache, the listening socket,
#: logs and the like (the LLM calls' and the store's connections are added by the caller).
DESCRIPTORS_KEPT = 256


@dataclass(frozen=True)
class ConnectionLimits:
    """What :func:`guarded_protocol` enforces on every connection."""

    header_timeout: float = 10.0  # [s] a request head must be complete this long after it began
    max_header_bytes: int = 64 * 1024  # [bytes] a larger request head is answered 431
    max_connections: int = 1024  # open client connections at most


def _response(status: int, reason: bytes, detail: str, extra: bytes = b"") -> bytes:
    body = json.dumps({"detail": detail}).encode()
    return (
        b"HTTP/1.1 %d %s\r\ncontent-type: application/json\r\ncontent-length: %d\r\n"
        b"connection: close\r\n%s\r\n" % (status, reason, len(body), extra)
    ) + body


class _Tally:
    """Counts evictions and refusals at the connection bound; logs them once per ``TALLY_S``."""

    def __init__(self, bound: int) -> None:
        self.bound = bound
        self.evicted = 0
        self.refused = 0
        self._flush: asyncio.TimerHandle | None = None

    def add(self, loop: asyncio.AbstractEventLoop, evicted: int = 0, refused: int = 0) -> None:
        self.evicted += evicted
        self.refused += refused
        if self._flush is None:
            self._flush = loop.call_later(TALLY_S, self.log)

    def log(self) -> None:
        self._flush = None
        log.warning(
            "at the bound of %d connections (ORACLE_MAX_CONNECTIONS) in the last %gs: closed %d "
            "waiting on their clients, refused %d new ones (every connection had a request in "
            "progress)",
            self.bound, TALLY_S, self.evicted, self.refused,
        )  # fmt: skip
        self.evicted = self.refused = 0


def guarded_protocol(limits: ConnectionLimits, base: type[Any] = AutoHTTPProtocol) -> type[Any]:
    """uvicorn's HTTP protocol class ``base`` with the ``limits`` of this module's docstring;
    one class per server (it holds the server's connections that wait on their clients)."""
    h11_based = issubclass(base, H11Protocol)
    #: Connections waiting on their client, oldest first (a dict keeps insertion order).
    waiting: dict[Any, None] = {}
    tally = _Tally(limits.max_connections)

    class GuardedProtocol(base):
        _head_timer: asyncio.TimerHandle | None = None
        #: [loop time] when the head now arriving began: its deadline runs from then. Its timer
        #: is set only once a ``data_received`` has ended with the head still incomplete (a
        #: head that arrives whole in one read, as nearly all do, costs no timer).
        _head_began: float | None = None
        _head_bytes = 0  # bytes fed to the parser of the head now arriving
        _seen_cycle: Any = None  # the request cycle of the last complete head seen
        _lingering = False  # answered and closing: what the client still sends is dropped
        _in_body = False  # httptools: between a head's end and its message's end

        def connection_made(self, transport: Any) -> None:
            super().connection_made(transport)
            if len(self.connections) > limits.max_connections:
                victim = next(iter(waiting), None)
                if victim is None:
                    tally.add(self.loop, refused=1)
                    detail = (
                        f"the oracle has its {limits.max_connections} connections open, each "
                        "with a request in progress; retry shortly"
                    )
                    transport.write(
                        _response(503, b"Service Unavailable", detail, b"retry-after: 1\r\n")
                    )
                    transport.close()  # at once: a flood of refusals holds no descriptors
                    return
                tally.add(self.loop, evicted=1)
                victim._close()
            waiting[self] = None
            self._arm()

        def data_received(self, data: bytes) -> None:
            if self._lingering:
                return
            cycle = self.cycle
            if self._head_began is None and (cycle is None or cycle.response_complete):
                self._head_began = self.loop.time()  # the first bytes of a new request
            limit = limits.max_header_bytes
            while data:
                counting = not self._body_arriving()
                if counting and len(data) > limit - self._head_bytes:
                    room = limit - self._head_bytes
                    piece, data = data[:room], data[room:]
                else:
                    piece, data = data, b""
                super().data_received(piece)
                if self.transport.is_closing():
                    return
                if self.cycle is not self._seen_cycle:
                    # A head completed in this piece; bytes after it began a body or a next head
                    # (a pipelined head is counted from the next piece on).
                    self._seen_cycle = self.cycle
                    self._head_bytes = 0
                    self._disarm()
                elif counting:
                    self._head_bytes += len(piece)
                    if self._head_bytes >= limit:
                        self._head_too_large()
                        return
            if self._head_began is not None and self._head_timer is None:  # a head incomplete
                self._head_timer = self.loop.call_at(
                    self._head_began + limits.header_timeout, self._head_late
                )
            if self._busy():
                waiting.pop(self, None)

        def on_response_complete(self) -> None:
            super().on_response_complete()
            if not self._busy() and not self.transport.is_closing():
                waiting[self] = None  # idle: waits on its client again (kept in place if it was)

        def connection_lost(self, exc: Exception | None) -> None:
            waiting.pop(self, None)
            self._disarm()
            super().connection_lost(exc)

        if h11_based:

            def _body_arriving(self) -> bool:
                return self.conn.their_state is h11.SEND_BODY

        else:

            def on_message_begin(self) -> None:
                self._in_body = False
                super().on_message_begin()

            def on_headers_complete(self) -> None:
                super().on_headers_complete()
                self._in_body = True

            def on_message_complete(self) -> None:
                self._in_body = False
                super().on_message_complete()

            def _body_arriving(self) -> bool:
                return self._in_body

        def _busy(self) -> bool:
            """Whether this connection's request has arrived whole and is being answered."""
            cycle = self.cycle
            return cycle is not None and not cycle.more_body and not cycle.response_complete

        def _arm(self) -> None:
            self._head_began = self.loop.time()
            self._head_timer = self.loop.call_at(
                self._head_began + limits.header_timeout, self._head_late
            )

        def _disarm(self) -> None:
            self._head_began = None
            if self._head_timer is not None:
                self._head_timer.cancel()
                self._head_timer = None

        def _close(self) -> None:
            waiting.pop(self, None)
            self._disarm()
            self.transport.close()

        def _head_late(self) -> None:
            self._head_timer = self._head_began = None
            log.info(
                "closed the connection of %s: no complete request head in %gs",
                self._who(), limits.header_timeout,
            )  # fmt: skip
            self.transport.close()

        def _head_too_large(self) -> None:
            log.info(
                "closed the connection of %s: its request head is over %d bytes",
                self._who(), limits.max_header_bytes,
            )  # fmt: skip
            self._disarm()
            cycle = self.cycle
            if cycle is None or cycle.response_complete:  # nothing else is being answered
                detail = (
                    f"request head (request line and headers) over {limits.max_header_bytes} "
                    "bytes (ORACLE_MAX_HEADER_BYTES)"
                )
                self.transport.write(_response(431, b"Request Header Fields Too Large", detail))
            # Read and drop what the client still sends for a while, then close: closing with
            # its bytes unread would reset the connection and lose the answer.
            self._lingering = True
            if self.transport.can_write_eof():
                self.transport.write_eof()
            self.transport.resume_reading()
            self.loop.call_later(LINGER_S, self.transport.close)

        def _who(self) -> str:
            return f"{self.client[0]}:{self.client[1]}" if self.client else "a client"

    return GuardedProtocol


def uvicorn_options(limits: ConnectionLimits, base: type[Any] = AutoHTTPProtocol) -> dict[str, Any]:
    """The arguments of ``uvicorn.run`` / ``uvicorn.Config`` that enforce ``limits``."""
    return {
        "http": guarded_protocol(limits, base),
        # h11's own limit (16 KiB by default) answers 400: ours must be met first.
        "h11_max_incomplete_event_size": 2 * limits.max_header_bytes,
    }


def fit_descriptors(max_connections: int, kept: int) -> int:
    """The connection bound that fits the process's open-file limit (``RLIMIT_NOFILE``) with
    ``kept`` descriptors to spare: ``max_connections`` when it fits, after raising the soft
    limit towards the hard one if needed; otherwise the most that fits, with a warning."""
    soft, hard = resource.getrlimit(resource.RLIMIT_NOFILE)
    need = max_connections + kept
    if soft != resource.RLIM_INFINITY and soft < need:
        raised = need if hard == resource.RLIM_INFINITY else min(need, hard)
        try:
            resource.setrlimit(resource.RLIMIT_NOFILE, (raised, hard))
            soft = raised
        except (ValueError, OSError) as exc:
            log.debug("could not raise RLIMIT_NOFILE to %d: %s", raised, exc)
    if soft == resource.RLIM_INFINITY or soft >= need:
        return max_connections
    fitted = max(1, soft - kept) if soft > kept else max(1, soft // 2)
    log.warning(
        "ORACLE_MAX_CONNECTIONS=%d does not fit the process's %d file descriptors "
        "(RLIMIT_NOFILE, hard limit %s) with %d kept for files and outgoing connections: "
        "at most %d connections",
        max_connections, soft, "unlimited" if hard == resource.RLIM_INFINITY else hard, kept,
        fitted,
    )  # fmt: skip
    return fitted
