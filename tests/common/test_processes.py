"""``common.processes``: the one launcher. A server starts with its log, is waited on until it
answers (an error naming the log and quoting its end when it exits or stays silent), is stopped
with SIGTERM then SIGKILL, and ends with the process that started it. The probes are tested
in-process; the processes are small Python children."""

from __future__ import annotations

import http.server
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from common import ports, processes
from common.ports import Holder, port_holder
from common.processes import (
    PortTaken,
    ServerProcess,
    StartError,
    free_port,
    http_ok,
    listening,
    log_tail,
    start,
    start_on_free_port,
    stop,
)
from fakes.local_llm import LocalLLM
from fakes.servers import Balancer, RedisProcess
from tests.helpers.processes import OracleProcess

ROOT = Path(__file__).resolve().parents[2]

#: A child that says it starts, then, by its mode: exits 3 (``exit``), listens on its port
#: (``serve``), listens and ignores SIGTERM (``stubborn``), or never listens (``mute``).
CHILD = """
import signal, socket, sys, time
mode, port = sys.argv[1], int(sys.argv[2])
print(f"child {mode} starting", flush=True)
if mode == "exit":
    sys.exit(3)
if mode == "stubborn":
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
if mode in ("serve", "stubborn"):
    s = socket.socket()
    s.bind(("127.0.0.1", port))
    s.listen()
    print("listening", flush=True)
time.sleep(600)
"""


class Child(ServerProcess):
    what = "the test child"
    poll = 0.02

    def __init__(self, log_path: Path, mode: str) -> None:
        super().__init__(log_path)
        self.mode = mode
        self.port = free_port()

    def command(self) -> list[str]:
        return [sys.executable, "-c", CHILD, self.mode, str(self.port)]

    def answers(self) -> bool:
        return listening(self.port)


class _Ready(http.server.BaseHTTPRequestHandler):
    status = 200

    def do_GET(self) -> None:
        if self.headers.get("X-Key", "k") != "k":
            self.send_response(401)
        else:
            self.send_response(self.status if self.path == "/ready" else 404)
        self.send_header("Content-Length", "0")
        self.end_headers()

    def log_message(self, *args: object) -> None:
        pass


@pytest.fixture
def ready_server() -> Iterator[str]:
    server = http.server.ThreadingHTTPServer(("127.0.0.1", 0), _Ready)
    threading.Thread(target=server.serve_forever, args=(0.05,), daemon=True).start()
    yield f"http://127.0.0.1:{server.server_address[1]}"
    server.shutdown()
    server.server_close()
    _Ready.status = 200


def test_http_ok_is_true_on_200_only(ready_server: str) -> None:
    assert http_ok(f"{ready_server}/ready")
    assert not http_ok(f"{ready_server}/ready", {"X-Key": "wrong"})  # 401
    assert not http_ok(f"{ready_server}/elsewhere")  # 404
    _Ready.status = 503
    assert not http_ok(f"{ready_server}/ready")
    assert not http_ok(f"http://127.0.0.1:{free_port()}/ready")  # nothing listens


def test_http_ok_does_not_ask_through_a_proxy(ready_server: str, monkeypatch) -> None:
    monkeypatch.setenv("http_proxy", f"http://127.0.0.1:{free_port()}")  # a dead proxy
    monkeypatch.delenv("no_proxy", raising=False)
    monkeypatch.delenv("NO_PROXY", raising=False)
    assert http_ok(f"{ready_server}/ready")


def test_listening_and_log_tail(ready_server: str, tmp_path: Path) -> None:
    assert listening(int(ready_server.rsplit(":", 1)[1]))
    assert not listening(free_port())
    assert log_tail(tmp_path / "none.log") == "" and log_tail(None) == ""
    (tmp_path / "a.log").write_text("x" * 10 + "the end")
    assert log_tail(tmp_path / "a.log", chars=7) == "the end"


def test_every_server_launcher_is_the_one_launcher() -> None:
    """The oracle the tests start, the real Redis and nginx, and the local LLM."""
    for launcher in (OracleProcess, RedisProcess, Balancer, LocalLLM):
        assert issubclass(launcher, ServerProcess), launcher


@pytest.mark.slow  # small Python children
def test_a_server_starts_answers_and_stops_with_sigterm(tmp_path: Path) -> None:
    with Child(tmp_path / "logs" / "child.log", "serve") as child:
        assert child.running() and listening(child.port)
    assert child.proc is not None and child.proc.returncode == -signal.SIGTERM
    assert "child serve starting\nlistening" in child.log()  # the log file, folder made


@pytest.mark.slow  # small Python children
def test_a_server_that_exits_is_an_error_naming_its_code_and_log(tmp_path: Path) -> None:
    log_path = tmp_path / "child.log"
    with pytest.raises(StartError) as raised:
        Child(log_path, "exit").start(timeout=60)
    message = str(raised.value)
    assert message.startswith("the test child exited with 3 before it answered")
    assert str(log_path) in message and message.endswith("child exit starting\n")
    assert isinstance(raised.value, RuntimeError)  # what the callers caught before


@pytest.mark.slow  # small Python children
def test_a_server_silent_past_its_timeout_is_stopped_and_named(tmp_path: Path) -> None:
    child = Child(tmp_path / "child.log", "mute")
    with pytest.raises(StartError, match=r"^the test child was not ready after 0\.5 s \(stopped\)"):
        child.start(timeout=0.5)
    assert child.proc is not None and child.proc.poll() is not None  # ended and reaped


@pytest.mark.slow  # small Python children
def test_a_server_that_ignores_sigterm_is_killed_after_the_stop_timeout(tmp_path: Path) -> None:
    child = Child(tmp_path / "child.log", "stubborn").start(timeout=60)
    child.stop(timeout=0.5)
    assert child.proc is not None and child.proc.returncode == -signal.SIGKILL


@pytest.mark.slow  # small Python children
def test_stdout_apart_and_an_environment_of_its_own(tmp_path: Path) -> None:
    code = "import os, sys; print(os.environ['PROBE']); print('err', file=sys.stderr)"
    process = start(
        [sys.executable, "-c", code], tmp_path / "err.log", stdout=tmp_path / "out.log",
        env={"PROBE": "mine"},
    )  # fmt: skip
    assert process.wait(60) == 0
    assert (tmp_path / "out.log").read_text() == "mine\n"
    assert (tmp_path / "err.log").read_text() == "err\n"
    stop(process)  # ended already: nothing to do


def _state(pid: int) -> str | None:
    """The process's state letter (Z: a zombie), or None once it is gone."""
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return None


@pytest.mark.slow  # a parent and its child
@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="PR_SET_PDEATHSIG is Linux's")
def test_a_server_ends_with_the_process_that_started_it_even_killed(tmp_path: Path) -> None:
    parent_code = (
        "import sys, time\n"
        "from pathlib import Path\n"
        "from common.processes import start\n"
        "child = start([sys.executable, '-c', 'import time; time.sleep(600)'], Path(sys.argv[1]))\n"
        "print(child.pid, flush=True)\n"
        "time.sleep(600)\n"
    )
    parent = subprocess.Popen(
        [sys.executable, "-c", parent_code, str(tmp_path / "child.log")],
        stdout=subprocess.PIPE,
        cwd=ROOT,
        env={**os.environ, "PYTHONPATH": str(ROOT)},
    )
    pid = None
    try:
        assert parent.stdout is not None
        pid = int(parent.stdout.readline())
        assert _state(pid) not in (None, "Z")
        parent.kill()  # SIGKILL: the parent cleans nothing up
        parent.wait(10)
        deadline = time.monotonic() + 30
        while _state(pid) not in (None, "Z") and time.monotonic() < deadline:
            time.sleep(0.05)
        assert _state(pid) in (None, "Z"), "the child outlived its killed parent"
    finally:
        parent.kill()
        parent.wait(10)
        if pid is not None and _state(pid) not in (None, "Z"):
            os.kill(pid, signal.SIGKILL)  # not left behind a failed test


def test_free_port_never_hands_out_a_port_twice_in_a_process() -> None:
    from concurrent.futures import ThreadPoolExecutor

    with ThreadPoolExecutor(8) as pool:
        handed = list(pool.map(lambda _: free_port(), range(200)))
    assert len(set(handed)) == len(handed)
    assert set(handed) <= ports._HANDED_OUT


def test_port_holder_tells_its_own_listener_from_another_and_from_none(ready_server: str) -> None:
    """In-process: this process's listener is its own; to a process that is not this one
    (no such pid) the same listener is foreign; a port nobody listens on is nobody's."""
    port = int(ready_server.rsplit(":", 1)[1])
    assert port_holder(os.getpid(), port) is Holder.OURS
    assert port_holder(2**31 - 1, port) is Holder.FOREIGN  # above any pid_max
    assert port_holder(os.getpid(), free_port()) is Holder.NOBODY


class _Foreign(http.server.BaseHTTPRequestHandler):
    """Another process's server that took the port first: it answers every path 200, as
    another test's oracle answers ``/ready`` or ``/health``."""

    def do_GET(self) -> None:
        body = b"foreign"
        self.send_response(200)
        self.send_header("Content-Length", str(len(body)))
        self.end_headers()
        self.wfile.write(body)

    def log_message(self, *args: object) -> None:
        pass


@pytest.fixture
def foreign_port() -> Iterator[int]:
    server = http.server.ThreadingHTTPServer(("127.0.0.1", 0), _Foreign)
    threading.Thread(target=server.serve_forever, args=(0.05,), daemon=True).start()
    yield int(server.server_address[1])
    server.shutdown()
    server.server_close()


#: ``python -m http.server`` serving ``whoami`` ("child") from its folder on ``argv[1]``.
def _http_child(port: int, folder: Path) -> list[str]:
    folder.mkdir(exist_ok=True)
    (folder / "whoami").write_text("child")
    return [sys.executable, "-m", "http.server", str(port), "--bind", "127.0.0.1",
            "--directory", str(folder)]  # fmt: skip


def _served(port: int) -> bytes:
    with processes._DIRECT.open(f"http://127.0.0.1:{port}/whoami", timeout=10) as answer:
        body: bytes = answer.read()
        return body


class HttpChild(ServerProcess):
    what = "the http child"
    poll = 0.02

    def __init__(self, folder: Path, port: int) -> None:
        super().__init__(folder / "child.log")
        self.folder = folder
        self.port = port

    def command(self) -> list[str]:
        return _http_child(self.port, self.folder / "www")

    def answers(self) -> bool:
        return http_ok(f"http://127.0.0.1:{self.port}/whoami")


@pytest.mark.slow  # small Python children
def test_a_server_whose_port_another_process_took_starts_again_on_its_own(
    tmp_path: Path, foreign_port: int
) -> None:
    """Handed a port that another server took first (free_port cannot reserve one: another
    xdist worker may be handed it too), the child cannot bind it, and the other server answers
    its probe: the old launcher called that ready. Now it waits for its own listener, and
    starts again on a fresh port when the child exits with the address in use."""
    with HttpChild(tmp_path, foreign_port) as child:
        assert child.port != foreign_port
        assert child.proc is not None and child.running()
        assert port_holder(child.proc.pid, child.port) is Holder.OURS
        assert _served(child.port) == b"child"
    assert b"address already in use" in (tmp_path / "child.log").read_bytes().lower()


@pytest.mark.slow  # small Python children
def test_a_kept_port_taken_by_another_process_is_an_error_not_a_false_ready(
    tmp_path: Path, foreign_port: int
) -> None:
    """A server that has served keeps its port (its clients know it): a restart that finds
    another process there fails, naming the port, instead of reporting that one ready."""
    child = HttpChild(tmp_path, foreign_port)
    child.movable = False
    with pytest.raises(PortTaken, match=f"port {foreign_port} is another process's") as raised:
        child.start(timeout=60)
    assert raised.value.port == foreign_port and isinstance(raised.value, StartError)
    assert child.proc is not None and child.proc.poll() is not None


@pytest.mark.slow  # small Python children
def test_start_on_free_port_moves_off_a_port_another_process_took(
    tmp_path: Path, foreign_port: int, monkeypatch
) -> None:
    """The launcher's function form (the local oracle, the fake teachers, the benchmarks'
    oracles): ``free_port`` hands out a port another server holds; the start is made again on
    the next one."""
    handed = iter([foreign_port])
    monkeypatch.setattr(processes, "free_port", lambda: next(handed, None) or free_port())
    process, port = start_on_free_port(
        lambda p: _http_child(p, tmp_path / "www"),
        lambda p: http_ok(f"http://127.0.0.1:{p}/whoami"),
        tmp_path / "child.log",
        what="the http child",
        timeout=60,
        poll=0.02,
    )
    try:
        assert port != foreign_port
        assert port_holder(process.pid, port) is Holder.OURS
        assert _served(port) == b"child"
    finally:
        stop(process)
