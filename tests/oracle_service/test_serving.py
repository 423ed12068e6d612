"""The connection limits on both of uvicorn's HTTP protocols (the image may lack httptools):
the header deadline, the header size, the connection bound; and the bound's fit to the
process's open-file limit."""

from __future__ import annotations

import asyncio
import contextlib
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from typing import Any

import pytest
import uvicorn
from fastapi import FastAPI
from uvicorn.protocols.http.h11_impl import H11Protocol

from oracle_service.http.serving import ConnectionLimits, uvicorn_options
from tests.conftest import ROOT
from tests.helpers.waits import wait_for

TIMEOUT = 0.5  # [s]


def bases() -> list[type]:
    found: list[type] = [H11Protocol]
    try:
        from uvicorn.protocols.http.httptools_impl import HttpToolsProtocol
    except ImportError:  # pragma: no cover - httptools not installed
        return found
    return [*found, HttpToolsProtocol]


def response(sock: socket.socket) -> tuple[bytes, bytes]:
    """One whole HTTP response, head and body: the server may send them in two segments, so a
    single ``recv`` can end after the head (and the next one start with this body)."""
    data = b""
    while b"\r\n\r\n" not in data:
        chunk = sock.recv(4096)
        assert chunk, f"the connection closed mid-response: {data!r}"
        data += chunk
    head, body = data.split(b"\r\n\r\n", 1)
    length = next(int(line.split(b":", 1)[1]) for line in head.split(b"\r\n")
                  if line.lower().startswith(b"content-length:"))  # fmt: skip
    while len(body) < length:
        chunk = sock.recv(4096)
        assert chunk, f"the connection closed mid-body: {body!r}"
        body += chunk
    return head, body


@pytest.mark.parametrize("base", bases(), ids=lambda b: b.__name__)
def test_an_unfinished_head_is_closed_and_a_whole_request_answered(base):
    app = FastAPI()

    @app.get("/ping")
    async def ping() -> dict[str, bool]:
        return {"ok": True}

    listener, port = bound()
    config = uvicorn.Config(
        app, host="127.0.0.1", port=port, **uvicorn_options(ConnectionLimits(TIMEOUT), base),
        log_level="warning", lifespan="off",
    )  # fmt: skip
    server = uvicorn.Server(config)
    thread = threading.Thread(target=server.run, kwargs={"sockets": [listener]}, daemon=True)
    thread.start()
    try:
        wait_for(lambda: server.started, what="uvicorn started", timeout=30, poll=0.02)
        for start in (b"", b"GET /ping HTTP/1.1\r\nHost: x\r\n"):
            with socket.create_connection(("127.0.0.1", port)) as sock:
                sock.sendall(start)
                sock.settimeout(TIMEOUT + 5)
                began = time.monotonic()
                assert sock.recv(1024) == b""
                assert time.monotonic() - began < TIMEOUT + 2
        with socket.create_connection(("127.0.0.1", port)) as sock:
            sock.settimeout(5)
            for _ in range(2):  # idle between requests longer than the deadline: kept alive
                sock.sendall(b"GET /ping HTTP/1.1\r\nHost: x\r\n\r\n")
                head, body = response(sock)
                assert head.startswith(b"HTTP/1.1 200") and body == b'{"ok":true}'
                time.sleep(TIMEOUT * 1.5)
    finally:
        server.should_exit = True
        thread.join(timeout=10)


def bound() -> tuple[socket.socket, int]:
    """A loopback socket bound here, on a port the system picks, and that port: the server in
    a thread serves on it. A port picked free and bound later by the server could be taken
    meanwhile by another test worker's server, whose answers the test would then read."""
    listener = socket.socket()
    listener.bind(("127.0.0.1", 0))
    return listener, int(listener.getsockname()[1])


@contextlib.contextmanager
def serving(limits: ConnectionLimits, base: type, loop: str = "auto") -> Iterator[int]:
    """A uvicorn with ``limits`` in a thread, serving ``GET /ping``: its port."""
    app = FastAPI()

    @app.get("/ping")
    async def ping() -> dict[str, bool]:
        return {"ok": True}

    listener, port = bound()
    config = uvicorn.Config(
        app, host="127.0.0.1", port=port, **uvicorn_options(limits, base), log_level="warning",
        lifespan="off", loop=loop,
    )  # fmt: skip
    server = uvicorn.Server(config)
    thread = threading.Thread(target=server.run, kwargs={"sockets": [listener]}, daemon=True)
    thread.start()
    try:
        wait_for(lambda: server.started, what="uvicorn started", timeout=30, poll=0.02)
        yield port
    finally:
        server.should_exit = True
        thread.join(timeout=10)


@pytest.mark.parametrize("base", bases(), ids=lambda b: b.__name__)
def test_a_head_over_the_limit_is_431_and_one_under_it_answered(base):
    limit = 4096
    with serving(ConnectionLimits(max_header_bytes=limit), base) as port:
        for size, status in ((limit, b"200"), (limit + 1, b"431"), (100 * limit, b"431")):
            with socket.create_connection(("127.0.0.1", port)) as sock:
                sock.settimeout(5)
                head = b"GET /ping HTTP/1.1\r\nHost: x\r\nX-Big: "
                sock.sendall(head + b"a" * (size - len(head) - 4) + b"\r\n\r\n")
                status_line, _ = response(sock)
                assert status_line.startswith(b"HTTP/1.1 " + status), (size, status_line)


@pytest.mark.parametrize("base", bases(), ids=lambda b: b.__name__)
def test_a_connection_over_the_bound_closes_the_oldest_waiting_one(base):
    with serving(ConnectionLimits(max_connections=3), base) as port:
        socks = [socket.create_connection(("127.0.0.1", port)) for _ in range(3)]
        try:
            time.sleep(0.2)  # accepted, in this order
            with socket.create_connection(("127.0.0.1", port)) as sock:
                sock.settimeout(5)
                sock.sendall(b"GET /ping HTTP/1.1\r\nHost: x\r\n\r\n")
                assert response(sock)[0].startswith(b"HTTP/1.1 200")
            socks[0].settimeout(5)
            assert socks[0].recv(1024) == b""  # the oldest, closed
            socks[1].settimeout(0.3)
            with pytest.raises(TimeoutError):
                socks[1].recv(1024)  # still open
        finally:
            for sock in socks:
                sock.close()


@pytest.mark.parametrize("base", bases(), ids=lambda b: b.__name__)
def test_a_head_that_arrives_whole_costs_no_timer(base, monkeypatch):
    """Fifty requests on one keep-alive connection, each head in one write: the one header
    timer set is the connection's own, from its opening (there was one more every request)."""
    armed: list[float] = []
    call_at = asyncio.BaseEventLoop.call_at

    def counting_call_at(loop: Any, when: float, callback: Any, *args: Any, **kw: Any) -> Any:
        if getattr(callback, "__name__", "") == "_head_late":
            armed.append(when)
        return call_at(loop, when, callback, *args, **kw)

    monkeypatch.setattr(asyncio.BaseEventLoop, "call_at", counting_call_at)
    with serving(ConnectionLimits(TIMEOUT), base, loop="asyncio") as port:
        with socket.create_connection(("127.0.0.1", port)) as sock:
            sock.settimeout(5)
            for _ in range(50):
                sock.sendall(b"GET /ping HTTP/1.1\r\nHost: x\r\n\r\n")
                assert response(sock)[0].startswith(b"HTTP/1.1 200")
    assert len(armed) == 1


@pytest.mark.serial  # a wall-clock window (0.45-0.75 s): not beside two other workers
@pytest.mark.parametrize("base", bases(), ids=lambda b: b.__name__)
def test_a_later_head_in_pieces_is_closed_at_its_deadline_from_its_first_byte(base):
    """On a kept-alive connection, a head sent in pieces: the deadline runs from its first
    byte, not from the last piece."""
    with serving(ConnectionLimits(TIMEOUT), base) as port:
        with socket.create_connection(("127.0.0.1", port)) as sock:
            sock.settimeout(TIMEOUT + 5)
            sock.sendall(b"GET /ping HTTP/1.1\r\nHost: x\r\n\r\n")
            assert response(sock)[0].startswith(b"HTTP/1.1 200")
            began = time.monotonic()
            sock.sendall(b"GET /ping HTTP/1.1\r\n")
            time.sleep(TIMEOUT * 0.6)
            sock.sendall(b"Host: x\r\n")  # more of it, not all
            assert sock.recv(1024) == b""  # closed, nothing answered
            took = time.monotonic() - began
    assert TIMEOUT - 0.05 < took < TIMEOUT * 1.5, took


FIT = """
import resource, logging
logging.basicConfig()
resource.setrlimit(resource.RLIMIT_NOFILE, ({soft}, {hard}))
from oracle_service.http.serving import fit_descriptors
print(fit_descriptors(1024, 256), resource.getrlimit(resource.RLIMIT_NOFILE)[0])
"""


@pytest.mark.slow  # a Python process
@pytest.mark.parametrize(
    ("soft", "hard", "bound", "raised"),
    [(300, 300, 44, 300), (300, 4000, 1024, 1280)],
    ids=["lowered", "soft-limit-raised"],
)
def test_the_bound_fits_the_open_file_limit(soft, hard, bound, raised):
    out = subprocess.run(
        [sys.executable, "-c", FIT.format(soft=soft, hard=hard)],
        capture_output=True, text=True, cwd=ROOT, timeout=60, check=True,
    )  # fmt: skip
    assert out.stdout.split() == [str(bound), str(raised)]
    assert ("does not fit" in out.stderr) == (bound < 1024)
