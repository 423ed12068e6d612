"""The header deadline on both of uvicorn's HTTP protocols (the image may lack httptools)."""

from __future__ import annotations

import socket
import threading
import time

import pytest
import uvicorn
from fastapi import FastAPI
from uvicorn.protocols.http.h11_impl import H11Protocol

from oracle_service.serving import header_deadline_protocol
from tests.conftest import free_port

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

    port = free_port()
    config = uvicorn.Config(
        app, host="127.0.0.1", port=port, http=header_deadline_protocol(TIMEOUT, base),
        log_level="warning", lifespan="off",
    )  # fmt: skip
    server = uvicorn.Server(config)
    thread = threading.Thread(target=server.run, daemon=True)
    thread.start()
    try:
        deadline = time.monotonic() + 10
        while not server.started and time.monotonic() < deadline:
            time.sleep(0.02)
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
