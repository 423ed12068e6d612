"""How the routes read a body (``oracle_service.http.routers._route.read_body``): what Starlette's
``Request.body()`` gives, without its stream (an async generator the event loop registers on
every request), given messages the way uvicorn gives them. The body rules over real HTTP are
``test_http_rules``."""

from __future__ import annotations

import asyncio
import json
import sys
from typing import Any

import pytest
from starlette.requests import ClientDisconnect, Request

from oracle_service.contract.schemas import Observation
from oracle_service.http.routers._route import read_body, whole_body
from tests.conftest import highway_obs

SCOPE = {"type": "http", "method": "POST", "path": "/recommend", "headers": []}


def request_of(*messages: dict[str, Any]) -> Request:
    queue = list(messages)

    async def receive() -> dict[str, Any]:
        return queue.pop(0)

    return Request(SCOPE, receive)


def parts(*chunks: bytes) -> list[dict[str, Any]]:
    return [
        {"type": "http.request", "body": chunk, "more_body": i < len(chunks) - 1}
        for i, chunk in enumerate(chunks)
    ]


@pytest.mark.parametrize(
    "chunks",
    [(b'{"a": 1}',), (b'{"a"', b"", b": 1}"), (b"",), (b"", b"{}"), (b"x" * 70000, b"y" * 3)],
    ids=["one", "three-with-an-empty-one", "empty", "empty-then-some", "large"],
)
def test_the_bytes_are_those_of_starlettes_body_and_kept_on_the_request(chunks):
    async def main() -> tuple[bytes, bytes, bytes]:
        starlette = await request_of(*parts(*chunks)).body()
        ours = request_of(*parts(*chunks))
        return starlette, await whole_body(ours), await ours.body()  # the last from the cache

    starlette, ours, again = asyncio.run(main())
    assert ours == starlette == again == b"".join(chunks)


def test_a_client_that_leaves_mid_body_is_a_client_disconnect():
    request = request_of(*parts(b'{"a": ', b"1")[:1], {"type": "http.disconnect"})

    async def main() -> bool:
        with pytest.raises(ClientDisconnect):
            await whole_body(request)
        return await request.is_disconnected()

    assert asyncio.run(main()) is True


def test_a_body_is_read_without_starlettes_stream():
    """``Request.stream`` is an async generator: the loop's hook runs for each one started
    (``read_body`` started one a request, by ``request.body()``)."""
    started: list[str] = []
    body = json.dumps(highway_obs()).encode()

    async def main() -> Observation:
        first, finalizer = sys.get_asyncgen_hooks()

        def firstiter(agen: Any) -> None:
            started.append(agen.ag_code.co_qualname)
            if first is not None:
                first(agen)

        sys.set_asyncgen_hooks(firstiter=firstiter, finalizer=finalizer)
        try:
            return await read_body(request_of(*parts(body[:100], body[100:])), Observation)
        finally:
            sys.set_asyncgen_hooks(firstiter=first, finalizer=finalizer)

    observation = asyncio.run(main())
    assert observation == Observation.model_validate_json(body, strict=True)
    assert started == []
