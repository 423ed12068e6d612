"""Servers in child processes: the one launcher that the oracle's, the fakes' and the real
servers' (Redis, nginx, the local LLM) all use.

A server is started with its output appended to a log file (:func:`start`), waited on until it
answers (:func:`wait_until`, with a probe such as :func:`listening` or :func:`http_ok`: a
:class:`StartError` naming the log and quoting its end when it exits first or does not answer in
time; with its port, only an answer from the server's own listener counts, and
:class:`PortTaken` says another process took the port first), and stopped with SIGTERM, then
SIGKILL (:func:`stop`). :func:`start_on_free_port` starts one on a port of :func:`free_port`,
and again on a fresh port when it loses its port that way. It ends with the process that
started it (:func:`die_with_parent`, Linux's PR_SET_PDEATHSIG), even one killed by SIGKILL.
:class:`ServerProcess` ties these together for a server with a command of its own (and its
:attr:`~ServerProcess.port`).

The standard library only: the trainer, the fakes and the benchmarks share it.
"""

from __future__ import annotations

import contextlib
import ctypes
import functools
import http.client
import os
import signal
import socket
import subprocess
import sys
import time
import urllib.error
import urllib.request
from abc import ABC, abstractmethod
from collections.abc import Callable, Iterator, Mapping, Sequence
from pathlib import Path
from typing import IO, Self

from common.ports import Holder, free_port, port_holder

__all__ = [
    "PortTaken",
    "ServerProcess",
    "StartError",
    "die_with_parent",
    "free_port",
    "http_ok",
    "kill",
    "listening",
    "log_tail",
    "start",
    "start_on_free_port",
    "stop",
    "wait_until",
]

# Loaded here, not in the forked child: a child must not import or load libraries before exec.
_LIBC = ctypes.CDLL(None, use_errno=True) if sys.platform.startswith("linux") else None
_PR_SET_PDEATHSIG = 1

#: Where a child's output goes: a file (appended to), an open binary file, or
#: ``subprocess.DEVNULL``.
Output = Path | IO[bytes] | int


#: Asks the server itself: a probe of a loopback server never goes through ``$http_proxy``.
_DIRECT = urllib.request.build_opener(urllib.request.ProxyHandler({}))


class StartError(RuntimeError):
    """A server that exited before it answered, or did not answer in time; the message names
    its log and quotes the log's end."""


class PortTaken(StartError):
    """A server that lost its port to another process before it bound it (:func:`free_port`
    cannot reserve one): it exited saying the address is in use, or another process holds the
    port; a launcher starts it again on a fresh port."""

    def __init__(self, message: str, port: int) -> None:
        super().__init__(message)
        self.port = port


#: How many starts a launcher makes on fresh ports when a server loses its port to another.
PORT_ATTEMPTS = 4

_IN_USE = b"address already in use"  # what uvicorn, nginx, redis-server and Python all log


def die_with_parent(sig: int = signal.SIGTERM) -> None:
    """In a child before exec (Linux): send it ``sig`` when the process that started it dies,
    even by SIGKILL, so that no worker, oracle or server outlives a killed supervisor. Linux
    ties this to the starting thread: start the child from a thread that outlives it.
    Elsewhere: nothing."""
    if _LIBC is not None:
        _LIBC.prctl(_PR_SET_PDEATHSIG, sig)


@contextlib.contextmanager
def _opened(output: Output) -> Iterator[IO[bytes] | int]:
    if isinstance(output, Path):
        output.parent.mkdir(parents=True, exist_ok=True)
        with output.open("ab") as f:  # the child keeps its own descriptor
            yield f
    else:
        yield output


def start(
    command: Sequence[str],
    log: Output,
    *,
    stdout: Output | None = None,
    env: Mapping[str, str] | None = None,
    cwd: Path | None = None,
    end_with_parent: int | None = signal.SIGTERM,
) -> subprocess.Popen[bytes]:
    """Run ``command`` with its stderr, and its stdout unless ``stdout`` says otherwise, into
    ``log``; ``env`` the whole environment (default: this process's). The child gets
    ``end_with_parent`` when this process dies (:func:`die_with_parent`); None leaves it
    untied, for a child that a short-lived thread (a pool's) starts, which Linux would
    otherwise end with that thread."""
    tie = None if end_with_parent is None else functools.partial(die_with_parent, end_with_parent)
    with contextlib.ExitStack() as files:
        err = files.enter_context(_opened(log))
        out = err if stdout is None else files.enter_context(_opened(stdout))
        return subprocess.Popen(
            list(command),
            env=None if env is None else dict(env),
            cwd=cwd,
            stdout=out,
            stderr=subprocess.STDOUT if stdout is None else err,
            preexec_fn=tie,
        )


def log_tail(path: Path | None, chars: int = 3000) -> str:
    """The last ``chars`` characters of the log at ``path`` ('' when there is none)."""
    if path is None:
        return ""
    try:
        return path.read_text(errors="replace")[-chars:]
    except OSError:
        return ""


def stop(process: subprocess.Popen[bytes], timeout: float = 10.0) -> None:
    """SIGTERM (a clean shutdown), then SIGKILL after ``timeout`` seconds; reaped either way.
    Nothing when it has ended already."""
    if process.poll() is not None:
        return
    process.terminate()
    try:
        process.wait(timeout=timeout)
    except subprocess.TimeoutExpired:
        kill(process)


def kill(process: subprocess.Popen[bytes]) -> None:
    """SIGKILL at once (a crash, mid-call if a call is in flight), and reap it."""
    if process.poll() is None:
        process.kill()
        process.wait()


def wait_until(
    answers: Callable[[], bool],
    process: subprocess.Popen[bytes],
    *,
    what: str,
    timeout: float,
    log_path: Path | None = None,
    poll: float = 0.05,
    stop_timeout: float = 10.0,
    port: int | None = None,
    log_offset: int = 0,
) -> None:
    """Poll ``answers()`` every ``poll`` seconds until it is true. :class:`StartError` when
    ``process`` exits first, or when ``timeout`` seconds pass (the process is then stopped,
    not left running behind a caller that gave up on it); its message names ``what`` and the
    log at ``log_path``, and quotes the log's end.

    With ``port``, an answer counts only when the socket listening there is ``process``'s own
    or a descendant's (:func:`~common.ports.port_holder`): another process that took the port
    first would answer a probe of a server that can no longer bind it.
    :class:`PortTaken` when the server exits saying the address is in use (its log past
    ``log_offset``, the size the log had when it started), or another process holds the port
    when it exits or its time is up."""
    deadline = time.monotonic() + timeout
    foreign = False  # another process was seen holding the port
    while True:
        code = process.poll()
        if code is not None:
            why = f"{what} exited with {code} before it answered"
            break
        if answers():
            if port is None:
                return
            holder = port_holder(process.pid, port)
            if holder in (Holder.OURS, Holder.UNKNOWN):
                return
            foreign = foreign or holder is Holder.FOREIGN
        if time.monotonic() > deadline:
            stop(process, stop_timeout)
            why = f"{what} was not ready after {timeout:g} s (stopped)"
            break
        time.sleep(poll)
    if port is not None and (
        foreign
        or port_holder(process.pid, port) is Holder.FOREIGN
        or _IN_USE in _log_since(log_path, log_offset)
    ):
        stop(process, stop_timeout)
        raise PortTaken(f"{why}: port {port} is another process's", port)
    if log_path is None:
        raise StartError(why)
    raise StartError(f"{why}; the end of its log {log_path}:\n{log_tail(log_path)}")


def _log_size(path: Path | None) -> int:
    try:
        return 0 if path is None else path.stat().st_size
    except OSError:
        return 0


def _log_since(path: Path | None, offset: int) -> bytes:
    """What the log at ``path`` holds past ``offset``, lower-cased (b'' without a log)."""
    if path is None:
        return b""
    try:
        with path.open("rb") as f:
            f.seek(offset)
            return f.read().lower()
    except OSError:
        return b""


def start_on_free_port(
    command: Callable[[int], Sequence[str]],
    answers: Callable[[int], bool],
    log: Output,
    *,
    what: str,
    timeout: float,
    log_path: Path | None = None,
    port: int | None = None,
    attempts: int = PORT_ATTEMPTS,
    poll: float = 0.05,
    stop_timeout: float = 10.0,
    stdout: Output | None = None,
    env: Mapping[str, str] | None = None,
    cwd: Path | None = None,
    end_with_parent: int | None = signal.SIGTERM,
) -> tuple[subprocess.Popen[bytes], int]:
    """Start ``command(port)`` (:func:`start`) on ``port`` (default :func:`free_port`) and wait
    until ``answers(port)`` from this very server (:func:`wait_until` with its port); a start
    that loses its port to another process (:class:`PortTaken`) is made again on a fresh port,
    ``attempts`` starts in all. Returns the process and its port. ``log_path`` is the file the
    errors name and the address-in-use message is looked for in (default ``log`` when it is
    one)."""
    if log_path is None and isinstance(log, Path):
        log_path = log

    def launch(port: int) -> subprocess.Popen[bytes]:
        return start(
            command(port), log, stdout=stdout, env=env, cwd=cwd, end_with_parent=end_with_parent
        )

    return _launch(
        launch,
        answers,
        free_port() if port is None else port,
        attempts=attempts,
        what=what,
        timeout=timeout,
        log_path=log_path,
        poll=poll,
        stop_timeout=stop_timeout,
    )


def _launch(
    launch: Callable[[int], subprocess.Popen[bytes]],
    answers: Callable[[int], bool],
    port: int,
    *,
    attempts: int,
    what: str,
    timeout: float,
    log_path: Path | None,
    poll: float,
    stop_timeout: float,
) -> tuple[subprocess.Popen[bytes], int]:
    """``launch(port)`` and :func:`wait_until` it answers on ``port``; again on a fresh port
    after a :class:`PortTaken`, ``attempts`` starts in all."""
    if attempts < 1:
        raise ValueError(f"attempts must be at least 1, not {attempts}")
    for attempt in range(1, attempts + 1):
        offset = _log_size(log_path)
        process = launch(port)
        try:
            wait_until(
                functools.partial(answers, port),
                process,
                what=what,
                timeout=timeout,
                log_path=log_path,
                poll=poll,
                stop_timeout=stop_timeout,
                port=port,
                log_offset=offset,
            )
            return process, port
        except PortTaken:
            if attempt == attempts:
                raise
            port = free_port()
    raise RuntimeError("unreachable: the last attempt returns or raises")


def cpu_seconds(pid: int) -> float | None:
    """The CPU time (user + system) process ``pid`` has used, from Linux's ``/proc``; None
    where it cannot be read (no such process, no ``/proc``)."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return None
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def listening(port: int, host: str = "127.0.0.1") -> bool:
    """Whether something accepts TCP connections on ``host:port`` now."""
    with socket.socket() as s:
        s.settimeout(0.5)
        return s.connect_ex((host, port)) == 0


def http_ok(url: str, headers: Mapping[str, str] | None = None, timeout: float = 1.0) -> bool:
    """Whether ``GET url`` answers 200 now (any other status, or no answer: False)."""
    request = urllib.request.Request(url, headers=dict(headers or {}))
    try:
        with _DIRECT.open(request, timeout=timeout) as response:
            return int(response.status) == 200
    except urllib.error.HTTPError as error:  # a status that is not 2xx: not ready
        error.close()
        return False
    except (OSError, http.client.HTTPException):  # not listening yet, or cut off mid-answer
        return False


class ServerProcess(ABC):
    """A server with a command of its own in a child process, its output in ``log_path``
    (and its stdout in ``stdout`` when given): :meth:`start` runs :meth:`command` and waits
    until :meth:`answers`; :meth:`stop` ends it (SIGTERM, then SIGKILL); a ``with`` block does
    both. A subclass gives the command and the probe, and may give the environment and
    ``cwd``."""

    #: What the errors call the server ("redis-server", "the local LLM").
    what = "the server"
    #: [s] the default wait of :meth:`start`.
    startup_timeout = 60.0
    #: [s] from SIGTERM to SIGKILL in :meth:`stop`.
    stop_timeout = 10.0
    #: [s] between two looks at a starting server.
    poll = 0.05
    #: The child's working directory (None: this process's).
    cwd: Path | None = None
    #: The TCP port it listens on, when it has one (a subclass sets it; :meth:`command` and
    #: :meth:`answers` read it): a start then counts only an answer from this very server.
    port: int | None = None
    #: Whether a start that loses :attr:`port` to another process may move the server to a
    #: fresh port; False once it has served, for its clients know that port.
    movable = True

    def __init__(
        self,
        log_path: Path,
        *,
        stdout: Output | None = None,
        end_with_parent: int | None = signal.SIGTERM,
    ) -> None:
        self.log_path = Path(log_path)
        self.stdout = stdout
        self.end_with_parent = end_with_parent
        self.proc: subprocess.Popen[bytes] | None = None

    @abstractmethod
    def command(self) -> list[str]:
        """The server's command line."""

    def environment(self) -> Mapping[str, str] | None:
        """The child's whole environment (default None: this process's)."""
        return None

    @abstractmethod
    def answers(self) -> bool:
        """Whether the started server serves now."""

    def start(self, timeout: float | None = None) -> Self:
        """Start the server and wait until it answers: :class:`StartError` with its log's end
        when it exits first or does not answer within ``timeout`` seconds (default
        :attr:`startup_timeout`). With a :attr:`port`, only an answer from this very server
        counts, and a start that loses the port to another process is made again on a fresh
        one (:func:`free_port`; :attr:`port` then says which) while :attr:`movable`."""
        wait = self.startup_timeout if timeout is None else timeout
        if self.port is None:
            self.proc = self._spawn()
            wait_until(
                self.answers,
                self.proc,
                what=self.what,
                timeout=wait,
                log_path=self.log_path,
                poll=self.poll,
                stop_timeout=self.stop_timeout,
            )
            return self

        def launch(port: int) -> subprocess.Popen[bytes]:
            self.port = port  # before command(): it names the port
            self.proc = self._spawn()
            return self.proc

        _launch(
            launch,
            lambda _port: self.answers(),
            self.port,
            attempts=PORT_ATTEMPTS if self.movable else 1,
            what=self.what,
            timeout=wait,
            log_path=self.log_path,
            poll=self.poll,
            stop_timeout=self.stop_timeout,
        )
        self.movable = False  # it served on this port: its clients know it
        return self

    def _spawn(self) -> subprocess.Popen[bytes]:
        return start(
            self.command(),
            self.log_path,
            stdout=self.stdout,
            env=self.environment(),
            cwd=self.cwd,
            end_with_parent=self.end_with_parent,
        )

    def running(self) -> bool:
        return self.proc is not None and self.proc.poll() is None

    def stop(self, timeout: float | None = None) -> None:
        """SIGTERM, then SIGKILL after ``timeout`` seconds (default :attr:`stop_timeout`)."""
        if self.proc is not None:
            stop(self.proc, self.stop_timeout if timeout is None else timeout)

    def kill(self) -> None:
        """SIGKILL at once: a crash."""
        if self.proc is not None:
            kill(self.proc)

    def log(self, chars: int = 4000) -> str:
        """The end of the server's log."""
        return log_tail(self.log_path, chars)

    def __enter__(self) -> Self:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()
