"""Pure ASGI middleware: the request body limit (413) and per-route request counting.

Both are plain ASGI (not ``BaseHTTPMiddleware``), so they add microseconds, not a task per
request.
"""

from __future__ import annotations

import json
from typing import Any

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


class BodyTooLarge(Exception):
    pass


async def _send_413(send: Any, limit: int) -> None:
    body = json.dumps({"detail": f"request body exceeds the limit of {limit} bytes"}).encode()
    await send(
        {
            "type": "http.response.start",
            "status": 413,
            "headers": [
                (b"content-type", b"application/json"),
                (b"content-length", str(len(body)).encode()),
                (b"connection", b"close"),
            ],
        }
    )
    await send({"type": "http.response.body", "body": body})


class ServiceMiddleware:
    """Refuses bodies over ``max_body_bytes`` before reading them; counts responses by route."""

    def __init__(self, app: Any, max_body_bytes: int, metrics: Metrics) -> None:
        self.app = app
        self.max_body_bytes = max_body_bytes
        self.metrics = metrics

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

        for name, value in scope.get("headers", ()):
            if name == b"content-length":
                try:
                    declared = int(value)
                except ValueError:
                    declared = -1
                if declared > limit:
                    self.metrics.requests.labels(route, "413").inc()
                    await _send_413(send, limit)
                    return
                break

        received = 0

        async def limited_receive() -> dict[str, Any]:
            nonlocal received
            message = await receive()
            if message["type"] == "http.request":
                received += len(message.get("body", b""))
                if received > limit:
                    raise BodyTooLarge()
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
