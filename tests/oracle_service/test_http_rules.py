"""One set of body rules for every route with a body, over real HTTP (a uvicorn on loopback).

Each rule is tried on every body route: the size limit (chunked too), content-type, a byte
order mark, deep nesting, bytes that are not UTF-8, a lone UTF-16 surrogate escape, strict
types, repeated keys. Then the connection rules: a head never finished, a body never finished.
"""

from __future__ import annotations

import json
import socket
import time
from collections.abc import Iterator
from typing import Any

import httpx
import pytest

from tests.conftest import highway_obs
from tests.helpers.processes import OracleProcess, running_oracle

pytestmark = [pytest.mark.slow, pytest.mark.integration]  # one oracle process for the module
ADMIN = {"X-Admin-Key": "admin-secret"}
LIMIT = 65536
HEADER_TIMEOUT = 1.0  # [s]

#: (method, path, a valid body, headers): every route that takes a body.
BODY_ROUTES: list[tuple[str, str, dict[str, Any], dict[str, str]]] = [
    ("POST", "/recommend", highway_obs(), {}),
    ("POST", "/recommend/batch", {"items": [highway_obs()]}, {}),
    ("POST", "/prompt", highway_obs(), {}),
    ("POST", "/label", {"items": [highway_obs()], "backend": "heuristic"}, {}),
    ("PUT", "/backend", {"chain": ["cache", "heuristic"]}, ADMIN),
    ("PUT", "/budget", {"limit_usd": 5}, ADMIN),  # an int for a float field is fine
]
IDS = [f"{method} {path}" for method, path, _, _ in BODY_ROUTES]


@pytest.fixture(scope="module")
def server(tmp_path_factory) -> Iterator[OracleProcess]:
    with running_oracle(
        tmp_path_factory.mktemp("http-rules"),
        ORACLE_ADMIN_KEY=ADMIN["X-Admin-Key"],
        ORACLE_MAX_BODY_BYTES=str(LIMIT),
        ORACLE_HEADER_TIMEOUT=str(HEADER_TIMEOUT),
    ) as process:
        yield process


def send(
    server: OracleProcess,
    method: str,
    path: str,
    content: Any,
    headers: dict[str, str],
    content_type: str | None = "application/json",
) -> httpx.Response:
    if content_type is not None:
        headers = {**headers, "content-type": content_type}
    return httpx.request(method, server.url + path, content=content, headers=headers, timeout=30)


def raw(body: dict[str, Any]) -> bytes:
    return json.dumps(body).encode()


@pytest.mark.parametrize(("method", "path", "body", "headers"), BODY_ROUTES, ids=IDS)
@pytest.mark.parametrize("content_type", [None, "text/plain", "application/x-www-form-urlencoded"])
def test_content_type_is_not_looked_at(server, method, path, body, headers, content_type):
    r = send(server, method, path, raw(body), headers, content_type=content_type)
    assert r.status_code in (200, 202), r.text


@pytest.mark.parametrize(("method", "path", "body", "headers"), BODY_ROUTES, ids=IDS)
def test_a_utf8_byte_order_mark_is_skipped(server, method, path, body, headers):
    r = send(server, method, path, b"\xef\xbb\xbf" + raw(body), headers)
    assert r.status_code in (200, 202), r.text


@pytest.mark.parametrize(("method", "path", "body", "headers"), BODY_ROUTES, ids=IDS)
def test_an_over_limit_body_is_413_chunked_or_not(server, method, path, body, headers):
    def chunks() -> Iterator[bytes]:
        for _ in range(LIMIT // 1000 + 5):
            yield b" " * 1000

    chunked = send(server, method, path, chunks(), headers)
    assert chunked.status_code == 413, chunked.text
    assert f"exceeds the limit of {LIMIT} bytes" in chunked.json()["detail"]
    sized = send(server, method, path, b" " * (LIMIT + 1), headers)
    assert sized.status_code == 413, sized.text


@pytest.mark.parametrize(("method", "path", "body", "headers"), BODY_ROUTES, ids=IDS)
def test_bytes_that_are_not_utf8_are_400(server, method, path, body, headers):
    text = raw(body)
    r = send(server, method, path, text[:-1] + b', "\xff\xfe": 1}', headers)
    assert r.status_code == 400, r.text
    assert "not UTF-8" in r.json()["detail"]


@pytest.mark.parametrize(("method", "path", "body", "headers"), BODY_ROUTES, ids=IDS)
def test_deep_nesting_is_422(server, method, path, body, headers):
    deep = b'{"x": ' + b"[" * 5000 + b"]" * 5000 + b"}"
    r = send(server, method, path, deep, headers)
    assert r.status_code == 422, r.text


@pytest.mark.parametrize(("method", "path", "body", "headers"), BODY_ROUTES, ids=IDS)
@pytest.mark.parametrize("where", ["key", "value"])
def test_a_lone_surrogate_escape_is_422_not_500(server, method, path, body, headers, where):
    text = raw(body).decode()
    if where == "key":  # the six ASCII characters \ud800, inside a JSON string
        text = text[:-1] + ', "\\ud800": 1}'
    else:
        key = next(iter(body))
        text = json.dumps({key: "\\ud800"}).replace("\\\\", "\\")
    assert "\\ud800" in text and text.isascii()
    r = send(server, method, path, text.encode(), headers)
    assert r.status_code == 422, r.text
    assert r.json()["detail"]


STRICT = [
    ("POST", "/recommend", {**highway_obs(), "kinematics": [[True, 100, 4, 25, 0]]}),
    ("POST", "/recommend", {**highway_obs(), "kinematics": [["1", 100, 4, 25, 0]]}),
    ("POST", "/recommend", {**highway_obs(), "lanes_count": "4"}),
    ("POST", "/recommend/batch", {"items": [{**highway_obs(), "lanes_count": "4"}]}),
    ("POST", "/prompt", {**highway_obs(), "ego_lane": "1"}),
    ("POST", "/label", {"items": [{**highway_obs(), "kinematics": [[1, "100", 4, 25, 0]]}]}),
    ("PUT", "/backend", {"chain": ["heuristic"], "surrogate_min_confidence": "0.5"}),
    ("PUT", "/budget", {"limit_calls": "10"}),
    ("PUT", "/budget", {"reset": "true"}),
    ("PUT", "/budget", {"reset": 1}),
]


@pytest.mark.parametrize(("method", "path", "body"), STRICT, ids=[f"{m} {p}" for m, p, _ in STRICT])
def test_types_are_strict(server, method, path, body):
    headers = ADMIN if method == "PUT" else {}
    r = send(server, method, path, raw(body), headers)
    assert r.status_code == 422, r.text
    assert all(error["loc"][0] == "body" for error in r.json()["detail"])


def test_json_integers_are_accepted_for_float_fields(server):
    body = {"env": "highway", "kinematics": [[1, 100, 4, 25, 0], [1, 30, 0, -5, 0]]}
    assert send(server, "POST", "/recommend", raw(body), {}).status_code == 200
    backend = {"chain": ["cache", "heuristic"], "surrogate_min_confidence": 1}
    assert send(server, "PUT", "/backend", raw(backend), ADMIN).status_code == 200


def test_a_repeated_key_is_last_wins(server):
    text = raw(highway_obs())
    twice = b'{"env": "roundabout", ' + text[1:]  # the later "env": "highway" wins
    r = send(server, "POST", "/prompt", twice, {})
    assert r.status_code == 200, r.text
    assert "roundabout" not in r.json()["system"]


def test_label_with_backend_cache_is_refused_at_submit(server):
    body = {"items": [highway_obs()], "backend": "cache"}
    r = send(server, "POST", "/label", raw(body), {})
    assert r.status_code == 422, r.text
    (error,) = r.json()["detail"]
    assert error["loc"] == ["body", "backend"] and "cannot label" in error["msg"]


def test_a_head_never_finished_is_closed_within_the_timeout(server):
    for start in (b"", b"POST /recommend HTTP/1.1\r\nHost: x\r\nContent-"):
        with socket.create_connection(("127.0.0.1", server.port)) as sock:
            sock.sendall(start)
            sock.settimeout(HEADER_TIMEOUT + 10)
            began = time.monotonic()
            assert sock.recv(1024) == b""  # closed by the server, nothing answered
            assert time.monotonic() - began < HEADER_TIMEOUT + 3
    assert send(server, "POST", "/recommend", raw(highway_obs()), {}).status_code == 200


def test_a_client_leaving_mid_body_is_one_log_line(server):
    before = server.log_path.read_text(errors="replace")
    with socket.create_connection(("127.0.0.1", server.port)) as sock:
        sock.sendall(
            b"POST /prompt HTTP/1.1\r\nHost: x\r\nContent-Length: 5000\r\n\r\n" + b'{"env": '
        )
        time.sleep(0.3)
    deadline = time.monotonic() + 5
    while time.monotonic() < deadline:
        new = server.log_path.read_text(errors="replace")[len(before) :]
        if "left before sending its whole body" in new:
            break
        time.sleep(0.05)
    assert "Traceback" not in new
    assert [line for line in new.splitlines() if "POST /prompt" in line] == [
        next(line for line in new.splitlines() if "left before" in line)
    ]
    metrics = send(server, "GET", "/metrics", None, {}).text
    assert 'oracle_http_requests_total{route="/prompt",status="499"} 1.0' in metrics
