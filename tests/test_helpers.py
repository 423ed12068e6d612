"""The tests' own helpers: ``tests.helpers.jobs`` asks a base URL through one client, one
connection, for a whole wait (``httpx.get`` at every poll built a client each time: ~30 ms of
CPU a poll); an oracle that is not ready in time is not left running."""

from __future__ import annotations

import json
import threading
from collections.abc import Iterator
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer

import pytest

from tests.helpers.jobs import results, wait_done
from tests.helpers.processes import OracleProcess


class _Job(BaseHTTPRequestHandler):
    """``GET /label/j``: running for the first polls, then done; ``/label/j/results``: 2 lines."""

    protocol_version = "HTTP/1.1"  # keep-alive, as the oracle's server
    polls = 0

    def do_GET(self) -> None:
        if self.path == "/label/j/results":
            body, kind = b'{"index": 0}\n{"index": 1}\n', "application/x-ndjson"
        else:
            type(self).polls += 1
            state = "running" if self.polls < 5 else "done"
            body = json.dumps({"state": state, "done": min(self.polls, 4)}).encode()
            kind = "application/json"
        self.send_response(200)
        self.send_header("Content-Type", kind)
        self.send_header("Content-Length", str(len(body)))
        self.end_headers()
        self.wfile.write(body)

    def log_message(self, *args: object) -> None:
        pass


class _CountingServer(ThreadingHTTPServer):
    daemon_threads = True
    connections = 0

    def get_request(self):  # type: ignore[no-untyped-def]
        self.connections += 1
        return super().get_request()


@pytest.fixture
def job_server() -> Iterator[_CountingServer]:
    _Job.polls = 0
    server = _CountingServer(("127.0.0.1", 0), _Job)
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    yield server
    server.shutdown()
    server.server_close()


def test_a_wait_on_a_base_url_polls_on_one_connection(job_server):
    url = f"http://127.0.0.1:{job_server.server_address[1]}"
    status = wait_done(url, "j", timeout=10, poll=0.01)
    assert status == {"state": "done", "done": 4} and _Job.polls == 5
    assert job_server.connections == 1  # five polls, one client
    assert [line["index"] for line in results(url, "j")] == [0, 1]


@pytest.mark.slow  # an oracle process, killed at once
def test_an_oracle_not_ready_in_time_is_killed(tmp_path):
    oracle = OracleProcess({}, tmp_path / "oracle.log")
    try:
        with pytest.raises(RuntimeError, match="not ready after"):
            oracle.start(timeout=0.01)
        assert oracle.proc is not None and oracle.proc.poll() is not None  # ended, and reaped
    finally:
        oracle.stop(sig="kill")
