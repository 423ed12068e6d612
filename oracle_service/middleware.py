"""Pure ASGI middleware: the API key (401/403; 400 for a key header sent twice), the body limit
(413) and deadline (408), per-route counting, and the last word on errors (every unhandled one is
a counted JSON 500).

Plain ASGI (not ``BaseHTTPMiddleware``, not a dependency resolved on every route), so the checks
cost microseconds on the hot path. Which routes need the API key and what label a request is
counted under come from the app's own routes (:class:`RouteTable`): a route needs the key when
it declares ``oracle_service.deps.api_key_header`` (``create_app`` gives it to every router but
the open one); a path no route declares (``/docs``, ``/openapi.json``, unknown paths) needs it.
"""

from __future__ import annotations

import asyncio
import hmac
import json
import logging
import re
from collections.abc import Sequence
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

    async def __call__(self, scope: Scope, receive: Any, send: Any) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        route, needs_key = self.routes.lookup(scope["path"])
        limit = self.max_body_bytes
        status_seen: list[int] = []

        async def counting_send(message: dict[str, Any]) -> None:
            if message["type"] == "http.response.start":
                status_seen.append(message["status"])
            await send(message)

        given_key: bytes | None = None
        declared = -1
        keys = dict.fromkeys(_KEY_HEADERS, 0)
        for name, value in scope.get("headers", ()):
            if name == b"content-length":
                try:
                    declared = int(value)
                except ValueError:
                    declared = -1
            elif name in keys:
                keys[name] += 1
                if name == b"x-api-key":
                    given_key = value
        repeated = [_KEY_HEADERS[name] for name, count in keys.items() if count > 1]
        if repeated:  # which one would count is up to whoever reads it: none does
            self.metrics.requests.labels(route, "400").inc()
            await _send_error(send, 400, f"more than one {repeated[0]} header: send it once")
            return
        if self.api_key is not None and needs_key:
            if given_key is None:
                self.metrics.requests.labels(route, "401").inc()
                await _send_error(send, 401, "missing X-API-Key header")
                return
            if not hmac.compare_digest(given_key, self.api_key):
                self.metrics.requests.labels(route, "403").inc()
                await _send_error(send, 403, "wrong X-API-Key")
                return
        if declared > limit:
            self.metrics.requests.labels(route, "413").inc()
            await _send_error(send, 413, str(BodyTooLarge(limit)), close=True)
            return

        received = 0
        body_done = False
        # The head has just been parsed (uvicorn calls the app at once): the body's deadline.
        body_deadline = asyncio.get_running_loop().time() + self.body_timeout

        async def limited_receive() -> dict[str, Any]:
            nonlocal received, body_done
            if body_done:  # a wait for the client's disconnect (a streamed answer): no deadline
                return await receive()
            try:
                async with asyncio.timeout_at(body_deadline):
                    message = await receive()
            except TimeoutError:
                raise BodyTimeout(self.body_timeout) from None
            if message["type"] == "http.request":
                received += len(message.get("body", b""))
                if received > limit:
                    raise BodyTooLarge(limit)
                body_done = not message.get("more_body", False)
            return message

        try:
            await self.app(scope, limited_receive, counting_send)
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
            if status_seen:
                self.metrics.requests.labels(route, str(status_seen[0])).inc()
