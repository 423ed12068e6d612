"""Pure ASGI middleware: the API key (401/403; 400 for a key header sent twice), the body limit
(413) and deadline (408), per-route counting, and the last word on errors (every unhandled one is
a counted JSON 500).

Plain ASGI (not ``BaseHTTPMiddleware``, not a dependency resolved on every route), so the checks
cost microseconds on the hot path. Which routes need the API key and what label a request is
counted under come from the app's own routes (:class:`RouteTable`): a route needs the key when
it declares ``oracle_service.http.deps.api_key_header`` (``create_app`` gives it to every router but
the open one); a path no route declares (``/docs``, ``/openapi.json``, unknown paths) needs it.
"""

from __future__ import annotations

import asyncio
import hmac
import json
import logging
import re
import weakref
from collections.abc import Callable, Sequence
from typing import Any

from starlette.requests import ClientDisconnect

from oracle_service.errors import BodyTimeout, BodyTooLarge
from oracle_service.metrics import Metrics

Scope = dict[str, Any]
log = logging.getLogger(__name__)

#: The status a request is counted under when its client left before the answer (nginx's).
CLIENT_GONE = 499
#: The key headers (as ASGI gives names: lower case) and how an answer names them.
_KEY_HEADERS = {b"x-api-key": "X-API-Key", b"x-admin-key": "X-Admin-Key"}


class RouteTable:
    """Route label and API-key need of a path, read from the app's routes on first use.

    A label is a route's path template (``/label/{job_id}``), or ``other`` for no route, so
    an attacker cannot grow the label set of the request counter.
    """

    def __init__(self, routes: Sequence[Any]) -> None:
        self._routes = routes  # the app's list; complete by the first request
        self._static: dict[str, tuple[str, bool]] | None = None
        self._templated: list[tuple[re.Pattern[str], str, bool]] = []

    def _build(self) -> dict[str, tuple[str, bool]]:
        static: dict[str, tuple[str, bool]] = {}
        for route in self._routes:
            path = getattr(route, "path", None)
            if not isinstance(path, str):
                continue
            needs_key = bool(getattr(route, "needs_api_key", True))
            if "{" in path:
                self._templated.append((route.path_regex, path, needs_key))
            else:  # several methods on one path: the key is needed if any of them needs it
                needs_key = needs_key or static.get(path, (path, False))[1]
                static[path] = (path, needs_key)
        self._static = static
        return static

    def lookup(self, path: str) -> tuple[str, bool]:
        """``(label, needs_api_key)`` of a request path."""
        static = self._static if self._static is not None else self._build()
        found = static.get(path)
        if found is not None:
            return found
        for regex, label, needs_key in self._templated:
            if regex.match(path):
                return label, needs_key
        return "other", True


async def _send_error(send: Any, status: int, detail: str, close: bool = False) -> None:
    body = json.dumps({"detail": detail}).encode()
    headers = [
        (b"content-type", b"application/json"),
        (b"content-length", str(len(body)).encode()),
    ]
    if close:
        headers.append((b"connection", b"close"))
    await send({"type": "http.response.start", "status": status, "headers": headers})
    await send({"type": "http.response.body", "body": body})


def _NO_LOOP() -> None:
    """A dead weak reference's answer: no loop."""


class _BodyDeadlines:
    """The body deadlines of one middleware's requests on one event loop, with one loop timer
    for them all (a timer per request, or per ``receive``, costs more than a cached answer's
    own work). Every deadline is the same ``timeout`` after its request began and the loop's
    clock never goes back, so the readers, kept in the order they began, are in deadline order:
    the timer waits for the oldest one's deadline, and is set again, for the oldest left, when it
    fires. A request whose body is whole before its deadline leaves no trace but a dict entry
    from its start to its end. It holds no reference to its loop (which is given to each call),
    so that a loop that is done with can go, with its entry in the middleware's weak table."""

    def __init__(self, timeout: float) -> None:
        self.timeout = timeout
        self.readers: dict[_BodyReader, None] = {}  # the requests in progress, oldest first
        self._armed = False  # the timer is set (it is never cancelled: it finds nothing due)

    def start(self, loop: asyncio.AbstractEventLoop, receive: Any, limit: int) -> _BodyReader:
        """The ``receive`` of a request whose head has just arrived: its deadline runs now."""
        reader = _BodyReader(receive, limit, loop.time() + self.timeout, self.timeout)
        self.readers[reader] = None
        if not self._armed:
            self._armed = True
            loop.call_at(reader.deadline, self._expire, loop, reader.deadline)
        return reader

    def end(self, reader: _BodyReader) -> None:
        """The request is answered (or given up): its deadline no longer matters."""
        self.readers.pop(reader, None)

    def _expire(self, loop: asyncio.AbstractEventLoop, when: float) -> None:
        self._armed = False
        # The loop runs a timer once its time is within the clock's resolution: what is due
        # is what was due at the time the timer was set for, as with asyncio.timeout_at.
        due = max(when, loop.time())
        while self.readers:  # oldest first: up to the first not yet due
            reader = next(iter(self.readers))
            if reader.deadline > due:
                self._armed = True
                loop.call_at(reader.deadline, self._expire, loop, reader.deadline)
                return
            del self.readers[reader]
            reader.expire()


class _BodyReader:
    """The ``receive`` the app is given: counts the body against the limit (413) and holds it
    to its deadline (408). A ``receive`` that waits on the client when the deadline passes is
    cancelled and raises :class:`BodyTimeout`; once it has passed, a ``receive`` that has to
    wait raises it at once, and one that the client's bytes already answer still returns them
    (``asyncio.timeout_at`` of the deadline around each ``receive``, which this replaces, did
    the same). After the last body message, nothing is held: a wait for the client's
    disconnect (a streamed answer) has no deadline."""

    __slots__ = ("_fired", "_receive", "_waiter", "deadline", "done", "expired", "limit",
                 "received", "timeout")  # fmt: skip

    def __init__(self, receive: Any, limit: int, deadline: float, timeout: float) -> None:
        self._receive = receive
        self.limit = limit
        self.deadline = deadline
        self.timeout = timeout
        self.received = 0
        self.done = False  # the body's last message was received
        self.expired = False  # the deadline passed before the body was whole
        self._waiter: asyncio.Task[Any] | None = None  # the task in ``receive`` now
        self._fired = False  # the deadline cancelled ``_waiter``

    async def __call__(self) -> dict[str, Any]:
        if self.done:
            return await self._receive()
        task = asyncio.current_task()
        if self.expired or task is None:
            try:
                async with asyncio.timeout_at(self.deadline):
                    message = await self._receive()
            except TimeoutError:
                raise BodyTimeout(self.timeout) from None
        else:
            self._waiter = task
            cancelling = task.cancelling()
            try:
                message = await self._receive()
            except asyncio.CancelledError:
                # The deadline's cancel, unless the task was also cancelled from outside.
                if self._fired and self._uncancel(task) <= cancelling:
                    raise BodyTimeout(self.timeout) from None
                raise
            finally:
                self._waiter = None
                if self._fired:  # the cancel came too late to interrupt the receive
                    self._uncancel(task)
        if message["type"] == "http.request":
            self.received += len(message.get("body", b""))
            if self.received > self.limit:
                raise BodyTooLarge(self.limit)
            self.done = not message.get("more_body", False)
        return message

    def _uncancel(self, task: asyncio.Task[Any]) -> int:
        self._fired = False
        return task.uncancel()

    def expire(self) -> None:
        """The deadline has passed (called by :class:`_BodyDeadlines`)."""
        if self.done:
            return
        self.expired = True
        if self._waiter is not None:
            self._fired = True
            self._waiter.cancel()


class ServiceMiddleware:
    """Refuses a request that repeats ``X-API-Key`` or ``X-Admin-Key`` (400: there is no
    telling which one counts), checks ``X-API-Key`` (when ``api_key`` is set) on the routes
    that declare it, refuses
    bodies over ``max_body_bytes`` (before reading them when they say their length, as soon
    as they pass it when chunked) and bodies not complete ``body_timeout`` [s] after the request
    reached the app (408, connection closed), counts responses by route and status, answers an
    exception no handler took with a JSON 500, and logs a client that left mid-request in one
    line."""

    def __init__(
        self,
        app: Any,
        max_body_bytes: int,
        metrics: Metrics,
        routes: Sequence[Any],
        api_key: str | None = None,
        body_timeout: float = 30.0,
    ) -> None:
        self.app = app
        self.max_body_bytes = max_body_bytes
        self.body_timeout = body_timeout
        self.metrics = metrics
        self.routes = RouteTable(routes)
        self.api_key = api_key.encode() if api_key else None
        self._counters: dict[tuple[str, int], Any] = {}  # the request counter's children
        # The deadlines of each event loop that served a request, and (in one tuple, read and
        # written at once by a server on another thread) those of the last one.
        self._by_loop: weakref.WeakKeyDictionary[asyncio.AbstractEventLoop, _BodyDeadlines] = (
            weakref.WeakKeyDictionary()
        )
        self._last: tuple[Callable[[], Any], _BodyDeadlines | None] = (_NO_LOOP, None)

    def _count(self, route: str, status: int) -> None:
        counter = self._counters.get((route, status))
        if counter is None:  # a bounded set: routes and HTTP statuses
            counter = self._counters[(route, status)] = self.metrics.requests.labels(
                route, str(status)
            )
        counter.inc()

    def _deadlines_of(self, loop: asyncio.AbstractEventLoop) -> _BodyDeadlines:
        last_loop, deadlines = self._last
        if deadlines is None or last_loop() is not loop:  # another loop than the last one
            deadlines = self._by_loop.get(loop)
            if deadlines is None:
                deadlines = self._by_loop[loop] = _BodyDeadlines(self.body_timeout)
            self._last = (weakref.ref(loop), deadlines)
        return deadlines

    async def __call__(self, scope: Scope, receive: Any, send: Any) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        route, needs_key = self.routes.lookup(scope["path"])
        limit = self.max_body_bytes

        given_key: bytes | None = None
        declared = -1
        api_keys = admin_keys = 0
        for name, value in scope.get("headers", ()):
            if name == b"content-length":
                try:
                    declared = int(value)
                except ValueError:
                    declared = -1
            elif name == b"x-api-key":
                api_keys += 1
                given_key = value
            elif name == b"x-admin-key":
                admin_keys += 1
        if api_keys > 1 or admin_keys > 1:  # which one would count is up to whoever reads it
            self._count(route, 400)
            repeated = _KEY_HEADERS[b"x-api-key" if api_keys > 1 else b"x-admin-key"]
            await _send_error(send, 400, f"more than one {repeated} header: send it once")
            return
        if self.api_key is not None and needs_key:
            if given_key is None:
                self._count(route, 401)
                await _send_error(send, 401, "missing X-API-Key header")
                return
            if not hmac.compare_digest(given_key, self.api_key):
                self._count(route, 403)
                await _send_error(send, 403, "wrong X-API-Key")
                return
        if declared > limit:
            self._count(route, 413)
            await _send_error(send, 413, str(BodyTooLarge(limit)), close=True)
            return

        status_seen: list[int] = []

        async def counting_send(message: dict[str, Any]) -> None:
            if message["type"] == "http.response.start":
                status_seen.append(message["status"])
            await send(message)

        # The head has just been parsed (uvicorn calls the app at once): the body's deadline.
        loop = asyncio.get_running_loop()
        deadlines = self._deadlines_of(loop)
        reader = deadlines.start(loop, receive, limit)
        try:
            await self.app(scope, reader, counting_send)
        except BodyTooLarge as exc:  # raised where no handler of the app could take it
            if status_seen:
                raise
            await _send_error(send, 413, str(exc), close=True)
            status_seen.append(413)
        except BodyTimeout as exc:
            if status_seen:
                raise
            log.info("%s %s: %s; answered 408, connection closed", scope["method"], route, exc)
            await _send_error(send, 408, str(exc), close=True)
            status_seen.append(408)
        except ClientDisconnect:
            log.info("%s %s: the client left before sending its whole body", scope["method"], route)
            status_seen[:] = status_seen or [CLIENT_GONE]
        except Exception:
            log.exception("%s %s failed", scope["method"], route)
            if status_seen:  # the answer has started: the connection can only be cut
                raise
            await _send_error(send, 500, "internal error; the oracle's log has the cause", True)
            status_seen.append(500)
        finally:
            deadlines.end(reader)
            if status_seen:
                self._count(route, status_seen[0])
