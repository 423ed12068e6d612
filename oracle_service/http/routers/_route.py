"""The one way a route is registered, and the one way a request body is read.

Every route is an :class:`OracleRoute`. An endpoint that takes only the request
(``async def f(request: Request) -> Response``) and reads its body with :func:`read_body` is
called directly: FastAPI's per-request work (solving dependencies, wrapping the call) buys such
an endpoint nothing and costs more than a cached answer. Any other endpoint gets FastAPI's
standard handler. Both are described by /docs and /openapi.json alike:
``openapi_extra=body_schema(Model)`` declares the body an endpoint reads itself.

Routers are made by :func:`oracle_router`. Every route of a router that is not ``open``
declares the API key (:data:`oracle_service.http.deps.api_key_header`, shown by the schema); the
middleware checks it for the routes that declare it (``oracle_service.http.middleware``), so a route
that carries the declaration still counts as taking only the request.

The body rules, the same on every route with a body: over ``ORACLE_MAX_BODY_BYTES`` → 413
(from the middleware, chunked or not); content-type is not looked at; a leading UTF-8 byte
order mark is skipped; not UTF-8 → 400; not JSON, nested too deep, or breaking the model → 422;
the JSON is validated strictly (no string for a number, no boolean for a number, no number for
a string; an integer where a float is expected is fine); a repeated key is last-wins.
"""

from __future__ import annotations

import asyncio
from collections.abc import Callable, Coroutine
from typing import Any, TypeVar

from fastapi import APIRouter, Request, Response
from fastapi.routing import APIRoute
from pydantic import BaseModel
from starlette.requests import ClientDisconnect
from starlette.routing import request_response

from oracle_service.contract.body import OFF_LOOP_BYTES, validate_body
from oracle_service.contract.schemas import ErrorDetail
from oracle_service.http.deps import ApiKey, api_key_header

M = TypeVar("M", bound=BaseModel)


class OracleRoute(APIRoute):
    """An ``APIRoute`` whose request-only endpoints are called without FastAPI's machinery."""

    @property
    def takes_only_the_request(self) -> bool:
        d = self.dependant
        return (
            d.request_param_name is not None
            and len(d.path_params + d.query_params + d.header_params + d.cookie_params) == 0
            and not d.body_params
            and d.response_param_name is None
            and d.background_tasks_param_name is None
            and all(sub.call is api_key_header for sub in d.dependencies)
        )

    @property
    def needs_api_key(self) -> bool:
        """Whether the route declares the API key (the middleware checks it)."""
        return any(sub.call is api_key_header for sub in self.dependant.dependencies)

    def __init__(self, path: str, endpoint: Callable[..., Any], **kwargs: Any) -> None:
        super().__init__(path, endpoint, **kwargs)
        if self.takes_only_the_request:
            # Starlette's wrapper: FastAPI's adds exit stacks for dependencies it has none of.
            self.app = request_response(self.get_route_handler())

    def get_route_handler(self) -> Callable[[Request], Coroutine[Any, Any, Response]]:
        if self.takes_only_the_request:
            return self.endpoint
        return super().get_route_handler()


#: What any route may answer before its own code runs (declared so that clients and
#: schema-driven fuzzers know them).
_BEFORE_THE_ROUTE: dict[int | str, dict[str, Any]] = {
    400: {"description": "the body is not JSON text (not UTF-8)", "model": ErrorDetail},
    413: {"description": "body over ORACLE_MAX_BODY_BYTES", "model": ErrorDetail},
}
_KEY_REFUSED: dict[int | str, dict[str, Any]] = {
    401: {"description": "no X-API-Key (when ORACLE_API_KEY is set)", "model": ErrorDetail},
    403: {"description": "wrong X-API-Key", "model": ErrorDetail},
}


def oracle_router(tag: str, *, open: bool = False) -> APIRouter:
    """A router of :class:`OracleRoute` routes; unless ``open``, they need ``X-API-Key``
    (when the service has one: ``ORACLE_API_KEY``)."""
    if open:
        return APIRouter(tags=[tag], route_class=OracleRoute, responses=_BEFORE_THE_ROUTE)
    return APIRouter(
        tags=[tag],
        route_class=OracleRoute,
        dependencies=[ApiKey],
        responses={**_BEFORE_THE_ROUTE, **_KEY_REFUSED},
    )


async def read_body(request: Request, model: type[M]) -> M:
    """The request's JSON body as ``model``, by the rules in this module's docstring."""
    body = await whole_body(request)
    if len(body) > OFF_LOOP_BYTES:
        return await asyncio.to_thread(validate_body, body, model)
    return validate_body(body, model)


async def whole_body(request: Request) -> bytes:
    """What ``await request.body()`` gives, read without Starlette's stream: an async
    generator, which the event loop registers in a weak set when it starts, inside an
    ``aclosing``, on every request. The same bytes, kept on the request where Starlette keeps
    them (so that a later ``request.body()`` gives them again), and the same
    ``ClientDisconnect`` when the client leaves before the body's end."""
    kept: bytes | None = getattr(request, "_body", None)  # Starlette's own cache of the body
    if kept is not None:
        return kept
    receive = request.receive
    chunks: list[bytes] = []
    while True:
        message = await receive()
        kind = message["type"]
        if kind == "http.request":
            chunk = message.get("body", b"")
            if chunk:
                chunks.append(chunk)
            if not message.get("more_body", False):
                break
        elif kind == "http.disconnect":
            request._is_disconnected = True  # as Request.stream marks it
            raise ClientDisconnect()
    request._stream_consumed = True
    body = request._body = b"".join(chunks)  # one chunk: joined without a copy
    return body


def body_schema(model: type[BaseModel]) -> dict[str, Any]:
    """``openapi_extra`` declaring ``model`` as the route's JSON body (for /docs and fuzzers),
    its nested models written out in place (none of the request models is recursive)."""
    schema = model.model_json_schema()
    defs = schema.pop("$defs", {})

    def inline(node: Any) -> Any:
        if isinstance(node, dict):
            ref = node.get("$ref")
            if isinstance(ref, str) and ref.startswith("#/$defs/"):
                return inline(defs[ref.removeprefix("#/$defs/")])
            return {key: inline(value) for key, value in node.items()}
        if isinstance(node, list):
            return [inline(value) for value in node]
        return node

    return {
        "requestBody": {
            "required": True,
            "content": {"application/json": {"schema": inline(schema)}},
        }
    }
