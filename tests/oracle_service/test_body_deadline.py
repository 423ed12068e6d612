"""The body deadline of :class:`~oracle_service.http.middleware.ServiceMiddleware` (issue 27, item
4) at the ASGI level, where its timing can be held to tens of milliseconds: the real middleware
in front of a small app that reads its whole body, given messages the way uvicorn gives them. The
same deadline over real sockets, fixed-length and chunked, is ``test_slow_clients``.

What it must do is what ``asyncio.timeout_at(deadline)`` around each ``receive`` did; what it
must not do is set a loop timer for every request, which cost more than a cached answer's own
work (BENCHMARKS.md, the cached ``/recommend`` ratio).
"""

from __future__ import annotations

import asyncio
import gc
import json
import logging
import time
import weakref
from collections.abc import Callable, Coroutine
from typing import Any

import pytest

from oracle_service.http.middleware import ServiceMiddleware
from oracle_service.metrics import Metrics

TIMEOUT = 0.5  # [s] ORACLE_BODY_TIMEOUT of these tests

Message = dict[str, Any]


async def whole_body_app(scope: dict[str, Any], receive: Any, send: Any) -> None:
    """Reads the body to its end and answers its length."""
    size = 0
    while True:
        message = await receive()
        if message["type"] == "http.disconnect":
            return
        size += len(message.get("body", b""))
        if not message.get("more_body", False):
            break
    body = json.dumps({"size": size}).encode()
    await send({"type": "http.response.start", "status": 200, "headers": []})
    await send({"type": "http.response.body", "body": body})


def middleware(app: Any = whole_body_app) -> ServiceMiddleware:
    return ServiceMiddleware(
        app, max_body_bytes=1 << 20, metrics=Metrics(), routes=[], body_timeout=TIMEOUT
    )


def scope() -> dict[str, Any]:
    return {"type": "http", "method": "POST", "path": "/recommend", "headers": []}


class Client:
    """One request's client side: the messages it has sent so far, and what it got back."""

    def __init__(self, *first: Message) -> None:
        self.inbox: asyncio.Queue[Message] = asyncio.Queue()
        for message in first:
            self.inbox.put_nowait(message)
        self.sent: list[Message] = []
        self.answered_at: float | None = None

    def body(self, data: bytes, more: bool = False) -> None:
        self.inbox.put_nowait({"type": "http.request", "body": data, "more_body": more})

    async def receive(self) -> Message:
        return await self.inbox.get()

    async def send(self, message: Message) -> None:
        self.sent.append(message)
        if message["type"] == "http.response.start":
            self.answered_at = time.monotonic()

    @property
    def status(self) -> int | None:
        return next((m["status"] for m in self.sent if m["type"] == "http.response.start"), None)

    @property
    def closes(self) -> bool:
        start = next(m for m in self.sent if m["type"] == "http.response.start")
        return (b"connection", b"close") in start["headers"]


def part(data: bytes, more: bool = True) -> Message:
    return {"type": "http.request", "body": data, "more_body": more}


def serve(mw: ServiceMiddleware, client: Client) -> Coroutine[Any, Any, None]:
    return mw(scope(), client.receive, client.send)


def test_a_whole_body_costs_no_timer_per_request(monkeypatch):
    """Two hundred requests whose bodies are there at once set at most one loop timer between
    them (``asyncio.timeout_at`` around each ``receive`` set one for every request)."""
    mw = middleware()
    timers: list[Callable[..., Any]] = []

    async def main() -> None:
        loop = asyncio.get_running_loop()
        call_at = loop.call_at

        def counting_call_at(when: float, callback: Callable[..., Any], *args: Any, **kw: Any):
            timers.append(callback)
            return call_at(when, callback, *args, **kw)

        monkeypatch.setattr(loop, "call_at", counting_call_at)
        clients = [Client(part(b'{"a": 1}', more=False)) for _ in range(200)]
        for client in clients:
            await serve(mw, client)
        assert {client.status for client in clients} == {200}

    asyncio.run(main())
    assert len(timers) <= 1, timers


@pytest.mark.serial  # a wall-clock window (0.49-0.75 s; a body 0.15 s before its deadline)
def test_a_body_late_at_its_deadline_is_408_and_one_on_time_is_answered(caplog):
    """Deadlines run from each request's start: of three requests begun 0.2 s apart whose
    bodies stall, the one whose body is finished before its deadline is answered, each other
    one is answered 408 (connection closed) at its own deadline."""
    mw = middleware()
    caplog.set_level(logging.INFO, logger="oracle_service.http.middleware")

    async def main() -> tuple[list[Client], list[float]]:
        clients, began, tasks = [], [], []
        for _ in range(3):
            client = Client(part(b'{"a": '))
            clients.append(client)
            began.append(time.monotonic())
            tasks.append(asyncio.create_task(serve(mw, client)))
            await asyncio.sleep(0.2)
        # after the first one's deadline, 0.15 s before the second one's
        await asyncio.sleep(began[1] + TIMEOUT - 0.15 - time.monotonic())
        clients[1].body(b"1}", more=False)
        await asyncio.gather(*tasks)
        return clients, began

    clients, began = asyncio.run(main())
    assert [client.status for client in clients] == [408, 200, 408]
    for i in (0, 2):
        took = clients[i].answered_at - began[i]
        assert TIMEOUT - 0.01 < took < TIMEOUT + 0.25, (i, took)
        assert clients[i].closes
        detail = json.loads(clients[i].sent[1]["body"])["detail"]
        assert detail == "request body not complete within 0.5 s of its head"
    assert json.loads(clients[1].sent[1]["body"]) == {"size": 8}
    assert sum("answered 408" in r.getMessage() for r in caplog.records) == 2


@pytest.mark.serial  # a wall-clock bound (refused within 0.8 s): not beside two other workers
def test_past_the_deadline_bytes_already_there_are_read_and_a_wait_is_408():
    """An app busy past the deadline still gets the body bytes that had arrived; only a
    ``receive`` that would have to wait for more is refused, at once."""

    def busy_app(reads: list[bytes]) -> Any:
        async def app(scope: dict[str, Any], receive: Any, send: Any) -> None:
            await asyncio.sleep(TIMEOUT + 0.1)  # busy (not in receive) past the deadline
            while True:
                message = await receive()
                reads.append(message.get("body", b""))
                if not message.get("more_body", False):
                    break
            await send({"type": "http.response.start", "status": 200, "headers": []})
            await send({"type": "http.response.body", "body": b"{}"})

        return app

    async def main() -> tuple[Client, list[bytes], Client, list[bytes], float]:
        whole_reads: list[bytes] = []
        whole = Client(part(b'{"a": '), part(b"1}", more=False))
        await middleware(busy_app(whole_reads))(scope(), whole.receive, whole.send)
        short_reads: list[bytes] = []
        short = Client(part(b'{"a": '))
        began = time.monotonic()
        await middleware(busy_app(short_reads))(scope(), short.receive, short.send)
        return whole, whole_reads, short, short_reads, time.monotonic() - began

    whole, whole_reads, short, short_reads, took = asyncio.run(main())
    assert whole.status == 200 and whole_reads == [b'{"a": ', b"1}"]
    assert short.status == 408 and short_reads == [b'{"a": ']
    assert took < TIMEOUT + 0.1 + 0.2  # refused as soon as it had to wait


def test_after_the_whole_body_a_wait_has_no_deadline():
    """Once the body is whole, a ``receive`` waiting for the client's disconnect (as a streamed
    answer does) is not cut at the deadline."""

    async def app(scope: dict[str, Any], receive: Any, send: Any) -> None:
        await receive()
        await send({"type": "http.response.start", "status": 200, "headers": []})
        message = await receive()  # the client's disconnect, after the deadline
        await send({"type": "http.response.body", "body": message["type"].encode()})

    async def main() -> Client:
        client = Client(part(b"{}", more=False))
        task = asyncio.create_task(middleware(app)(scope(), client.receive, client.send))
        await asyncio.sleep(TIMEOUT + 0.1)
        client.inbox.put_nowait({"type": "http.disconnect"})
        await task
        return client

    client = asyncio.run(main())
    assert client.status == 200 and client.sent[1]["body"] == b"http.disconnect"


def test_a_cancel_from_outside_stays_a_cancel():
    """The deadline turns only its own cancellation into a 408: a request cancelled from
    outside while it waits for its body (the server shutting down) is cancelled."""

    async def main() -> Client:
        client = Client(part(b'{"a": '))
        task = asyncio.create_task(serve(middleware(), client))
        await asyncio.sleep(0.05)
        task.cancel()
        with pytest.raises(asyncio.CancelledError):
            await task
        return client

    client = asyncio.run(main())
    assert client.sent == []


@pytest.mark.parametrize("loop_factory", ["asyncio", "uvloop"])
def test_one_middleware_holds_deadlines_on_each_loop_it_serves(loop_factory):
    """One app served by one event loop after another (a test client each, or a restart in
    process), on asyncio's loop and on uvloop (the server's): each loop's requests get their
    deadlines."""
    mw = middleware()

    async def one_slow_and_one_whole() -> tuple[int | None, int | None]:
        slow, whole = Client(part(b'{"a": ')), Client(part(b"{}", more=False))
        await asyncio.gather(serve(mw, slow), serve(mw, whole))
        return slow.status, whole.status

    for _ in range(2):
        if loop_factory == "uvloop":
            uvloop = pytest.importorskip("uvloop")
            statuses = uvloop.run(one_slow_and_one_whole())
        else:
            statuses = asyncio.run(one_slow_and_one_whole())
        assert statuses == (408, 200)


def test_a_loop_done_with_is_not_kept_by_the_middleware():
    """The deadlines kept per loop let a finished loop go (a test client's, say), even with
    their timer still set on it."""
    mw = middleware()
    loops: list[weakref.ref[asyncio.AbstractEventLoop]] = []

    async def main() -> None:
        loops.append(weakref.ref(asyncio.get_running_loop()))
        client = Client(part(b"{}", more=False))
        await serve(mw, client)  # its deadline's timer is left set on the loop
        assert client.status == 200

    asyncio.run(main())
    gc.collect()
    assert loops[0]() is None
    asyncio.run(main())  # and the next loop is served
