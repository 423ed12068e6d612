"""Pure ASGI middleware: the API key (401/403), the body limit (413), per-route counting.

Plain ASGI (not ``BaseHTTPMiddleware``, not a FastAPI dependency on every route), so the checks
cost microseconds on the hot path. The API key is checked here rather than in a dependency
because dependency resolution per request costs more than a cached answer; the OpenAPI schema
still declares the key (see ``oracle_service.app``).
"""

from __future__ import annotations

import hmac
import json
from typing import Any

from oracle_service.errors import BodyTooLarge
from oracle_service.metrics import Metrics

Scope = dict[str, Any]

# Route labels for the request counter: fixed paths, so an attacker cannot grow its label set.
_ROUTES = (
    "/recommend/batch", "/recommend", "/prompt", "/backend", "/budget", "/label", "/health",
    "/ready", "/metrics", "/docs", "/openapi.json",
)  # fmt: skip


def route_label(path: str) -> str:
    for route in _ROUTES:
        if path == route or path.startswith(route + "/"):
            return route
    return "other"


#: Paths that answer without the API key.
OPEN_PATHS = frozenset({"/health"})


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


async def _send_413(send: Any, limit: int) -> None:
    await _send_error(send, 413, f"request body exceeds the limit of {limit} bytes", close=True)


class ServiceMiddleware:
    """Checks ``X-API-Key`` (when ``api_key`` is set), refuses bodies over ``max_body_bytes``
    before reading them, and counts responses by route and status."""

    def __init__(
        self, app: Any, max_body_bytes: int, metrics: Metrics, api_key: str | None = None
    ) -> None:
        self.app = app
        self.max_body_bytes = max_body_bytes
        self.metrics = metrics
        self.api_key = api_key.encode() if api_key else None

    async def __call__(self, scope: Scope, receive: Any, send: Any) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        route = route_label(scope["path"])
        limit = self.max_body_bytes
        status_seen: list[int] = []

        async def counting_send(message: dict[str, Any]) -> None:
            if message["type"] == "http.response.start":
                status_seen.append(message["status"])
            await send(message)

        given_key: bytes | None = None
        declared = -1
        for name, value in scope.get("headers", ()):
            if name == b"content-length":
                try:
                    declared = int(value)
                except ValueError:
                    declared = -1
            elif name == b"x-api-key":
                given_key = value
        if self.api_key is not None and scope["path"] not in OPEN_PATHS:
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
            await _send_413(send, limit)
            return

        received = 0

        async def limited_receive() -> dict[str, Any]:
            nonlocal received
            message = await receive()
            if message["type"] == "http.request":
                received += len(message.get("body", b""))
                if received > limit:
                    raise BodyTooLarge(limit)
            return message

        try:
            await self.app(scope, limited_receive, counting_send)
        except BodyTooLarge:
            if not status_seen:
                await _send_413(send, limit)
                status_seen.append(413)
        finally:
            if status_seen:
                self.metrics.requests.labels(route, str(status_seen[0])).inc()
