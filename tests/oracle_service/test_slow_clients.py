"""Slow and oversize clients against a real ``python -m oracle_service`` on loopback, over raw
sockets (issue 27, item 4): a body that trickles in, fixed-length or chunked, is answered 408
at its deadline; an oversize head is answered 431 at once and never held in memory; connections
beyond the bound close the ones waiting longest on their clients, or are refused when every
connection is busy. Normal requests are answered all along. Then the same limits in the
repository's nginx config in front of the oracle.
"""

from __future__ import annotations

import select
import socket
import time
from collections.abc import Iterator
from pathlib import Path

import httpx
import pytest

from tests.conftest import highway_obs
from tests.helpers.processes import OracleProcess, running_oracle
from tests.helpers.servers import nginx_balancer

pytestmark = [
    pytest.mark.slow,
    pytest.mark.integration,
]  # one oracle process for the module, and nginx
KEY = {"X-API-Key": "k-slow"}
BODY_TIMEOUT = 1.0  # [s]
BOUND = 20  # ORACLE_MAX_CONNECTIONS
HEAD_LIMIT = 65536  # ORACLE_MAX_HEADER_BYTES's default


@pytest.fixture(scope="module")
def server(tmp_path_factory) -> Iterator[OracleProcess]:
    with running_oracle(
        tmp_path_factory.mktemp("slow-clients"),
        ORACLE_API_KEY=KEY["X-API-Key"],
        ORACLE_BODY_TIMEOUT=str(BODY_TIMEOUT),
        ORACLE_MAX_CONNECTIONS=str(BOUND),
        ORACLE_HEADER_TIMEOUT="60",  # out of the way: only the limits under test close
    ) as process:
        yield process


def answered(server: OracleProcess) -> int:
    """A normal request, on a connection of its own."""
    with httpx.Client(base_url=server.url, headers=KEY, timeout=10) as http:
        return http.post("/recommend", json=highway_obs()).status_code


def rss(pid: int) -> int:
    """[bytes] resident memory of a process."""
    status = Path(f"/proc/{pid}/status").read_text()
    return (
        int(next(line for line in status.splitlines() if line.startswith("VmRSS:")).split()[1])
        * 1024
    )


def closed(sock: socket.socket, within: float) -> bool:
    """Whether the peer closed (or reset) ``sock`` within ``within`` seconds, reading whatever
    it sent before."""
    deadline = time.monotonic() + within
    while (left := deadline - time.monotonic()) > 0:
        if not select.select([sock], [], [], left)[0]:
            return False
        try:
            if not sock.recv(65536):
                return True
        except OSError:
            return True
    return False


def head_until_answered(socks: list[socket.socket], total: int, within: float) -> list[bytes]:
    """Push a request head with an endless header (up to ``total`` bytes) down every socket at
    once, whatever comes back, as an attacker would; what each received once its connection is
    gone, all ``total`` bytes are sent, or ``within`` seconds have passed."""
    start = b"POST /recommend HTTP/1.1\r\nHost: x\r\nContent-Length: 2\r\nX-Big: "
    chunk = b"a" * (256 * 1024)
    pending = {s: start for s in socks}
    sent = dict.fromkeys(socks, 0)
    got = {s: b"" for s in socks}
    reading, writing = set(socks), set(socks)
    deadline = time.monotonic() + within
    while (reading or writing) and time.monotonic() < deadline:
        readable, writable, _ = select.select(list(reading), list(writing), [], 0.5)
        for s in readable:
            try:
                data = s.recv(65536)
            except OSError:
                data = b""
            got[s] += data
            if not data:
                reading.discard(s)
        for s in writable:
            try:
                n = s.send(pending[s])
            except OSError:  # reset or closed: the oracle is done with it
                writing.discard(s)
                reading.discard(s)
                continue
            sent[s] += n
            pending[s] = pending[s][n:] or chunk
            if sent[s] >= total:
                writing.discard(s)
    return [got[s] for s in socks]


@pytest.mark.parametrize("framing", ["content-length", "chunked"])
def test_a_slow_body_is_answered_408_at_its_deadline(server, framing):
    head = b"POST /recommend HTTP/1.1\r\nHost: x\r\nX-API-Key: k-slow\r\n"
    if framing == "chunked":
        head += b"Transfer-Encoding: chunked\r\n\r\n"
        trickle = b"4\r\n    \r\n"  # a chunk of 4 spaces (JSON whitespace)
    else:
        head += b"Content-Length: 100000\r\n\r\n"
        trickle = b" " * 40
    with socket.create_connection(("127.0.0.1", server.port)) as sock:
        sock.sendall(head)
        began, got, normal = time.monotonic(), b"", None
        while time.monotonic() - began < BODY_TIMEOUT + 5:  # 400 B/s: far slower than a body's
            if select.select([sock], [], [], 0.1)[0]:
                data = sock.recv(4096)
                got += data
                if not data or b'"}' in got:
                    break
                continue
            sock.sendall(trickle)
            if normal is None and time.monotonic() - began > BODY_TIMEOUT / 2:
                normal = answered(server)  # the replica answers others meanwhile
        took = time.monotonic() - began
        assert got.startswith(b"HTTP/1.1 408"), got[:300]
        assert b"connection: close" in got.lower() and b"not complete within 1 s" in got
        assert BODY_TIMEOUT - 0.1 < took < BODY_TIMEOUT + 3
        assert closed(sock, within=3)
    assert normal == 200
    assert "answered 408" in server.log()


def test_an_oversize_head_is_431_at_once_and_never_held_in_memory(server):
    # Under the limit, with no key: refused as every keyless request is.
    with socket.create_connection(("127.0.0.1", server.port)) as sock:
        sock.sendall(b"GET /health HTTP/1.1\r\nHost: x\r\nX-Big: " + b"a" * (HEAD_LIMIT // 2))
        sock.sendall(b"\r\n\r\n")
        sock.settimeout(10)
        assert sock.recv(4096).startswith(b"HTTP/1.1 200")
    socks = [socket.create_connection(("127.0.0.1", server.port)) for _ in range(4)]
    try:
        head_until_answered(socks[:1], 60_000_000, within=10)  # warm up the refusal's path
        before = rss(server.proc.pid)
        began = time.monotonic()
        answers = head_until_answered(socks[1:], 60_000_000, within=15)
        took = time.monotonic() - began
        grew = rss(server.proc.pid) - before
    finally:
        for sock in socks:
            sock.close()
    for got in answers:  # before the key (none was given) and before the body
        assert got.startswith(b"HTTP/1.1 431"), got[:300]
        assert b"ORACLE_MAX_HEADER_BYTES" in got
    assert took < 10
    assert grew < 20 * 1024 * 1024, f"RSS grew by {grew / 2**20:.0f} MiB"
    assert answered(server) == 200


def test_slow_heads_beyond_the_bound_close_the_oldest_and_others_are_answered(server):
    socks: list[socket.socket] = []
    try:
        for _ in range(2 * BOUND):  # each sends half a head, then nothing
            sock = socket.create_connection(("127.0.0.1", server.port))
            sock.sendall(b"POST /recommend HTTP/1.1\r\nHost: x\r\n")
            socks.append(sock)
            time.sleep(0.01)  # accepted in this order
        assert answered(server) == 200  # its connection closed the oldest waiting one
        oldest, newest = socks[: BOUND + 1], socks[BOUND + 1 :]
        assert all(closed(sock, within=3) for sock in oldest)
        assert not any(closed(sock, within=0.1) for sock in newest)
        assert answered(server) == 200
    finally:
        for sock in socks:
            sock.close()


def test_beyond_the_bound_with_every_connection_busy_is_503_and_then_answered(
    oracle_server, fake_openai
):
    fake_openai.latency = 2.0  # [s] every connection's request waits on the LLM this long
    server = oracle_server(
        ORACLE_CHAIN="openai,heuristic",
        OPENAI_BASE_URL=fake_openai.base_url,
        OPENAI_API_KEY="test",
        ORACLE_MAX_CONNECTIONS=str(BOUND),
        ORACLE_LLM_CONCURRENCY=str(BOUND),
    )
    body = httpx.Request("POST", "/", json=highway_obs()).content
    request = b"POST /recommend HTTP/1.1\r\nHost: x\r\nContent-Length: %d\r\n\r\n%s" % (
        len(body),
        body,
    )
    busy = [socket.create_connection(("127.0.0.1", server.port)) for _ in range(BOUND)]
    try:
        for sock in busy:
            sock.sendall(request)
        deadline = time.monotonic() + 10
        while fake_openai.calls < 1 and time.monotonic() < deadline:
            time.sleep(0.05)
        time.sleep(0.3)  # every request read and waiting on the LLM's answer
        with socket.create_connection(("127.0.0.1", server.port)) as extra:
            got, ended = b"", False
            try:
                extra.sendall(request)
            except OSError:
                pass  # already closed by the oracle
            while not ended and select.select([extra], [], [], 5)[0]:
                try:
                    data = extra.recv(4096)
                except OSError:
                    data = b""
                got += data
                ended = not data
        # Refused, at once: a 503 (unless the close reset it away), never an answer.
        assert ended and (got == b"" or got.startswith(b"HTTP/1.1 503")), got[:300]
        if got:
            assert b"retry-after: 1" in got.lower() and b"request in progress" in got
        for sock in busy:  # the busy ones are answered as usual
            sock.settimeout(15)
            assert sock.recv(4096).startswith(b"HTTP/1.1 200")
    finally:
        for sock in busy:
            sock.close()
    # Once they are answered, a new connection is too.
    assert httpx.post(server.url + "/prompt", json=highway_obs(), timeout=10).status_code == 200


def test_the_balancer_refuses_an_oversize_head_as_the_oracle_does(server, tmp_path):
    with nginx_balancer([server.url], tmp_path / "nginx") as balancer:
        r = httpx.get(balancer.url + "/health", headers={"X-Big": "a" * 9000}, timeout=10)
        assert r.status_code == 431 and "balancer" in r.json()["detail"]
        r = httpx.post(balancer.url + "/recommend", json=highway_obs(), headers=KEY, timeout=10)
        assert r.status_code == 200
