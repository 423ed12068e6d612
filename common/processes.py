"""Servers in child processes: the one launcher that the oracle's, the fakes' and the real
servers' (Redis, nginx, the local LLM) all use.

A server is started with its output appended to a log file (:func:`start`), waited on until it
answers (:func:`wait_until`, with a probe such as :func:`listening` or :func:`http_ok`: a
:class:`StartError` naming the log and quoting its end when it exits first or does not answer in
time), and stopped with SIGTERM, then SIGKILL (:func:`stop`). It ends with the process that
started it (:func:`die_with_parent`, Linux's PR_SET_PDEATHSIG), even one killed by SIGKILL.
:class:`ServerProcess` ties these together for a server with a command of its own.

The standard library only: the trainer, the fakes and the benchmarks share it.
"""

from __future__ import annotations

import contextlib
import ctypes
import functools
import http.client
import signal
import socket
import subprocess
import sys
import threading
import time
import urllib.error
import urllib.request
from abc import ABC, abstractmethod
from collections.abc import Callable, Iterator, Mapping, Sequence
from pathlib import Path
from typing import IO, Self

__all__ = [
    "ServerProcess",
    "StartError",
    "die_with_parent",
    "free_port",
    "http_ok",
    "kill",
    "listening",
    "log_tail",
    "start",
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


def die_with_parent(sig: int = signal.SIGTERM) -> None:
    """In a child before exec (Linux): send it ``sig`` when the process that started it dies,
    even by SIGKILL, so that no worker, oracle or server outlives a killed supervisor. Linux
    ties this to the starting thread: start the child from a thread that outlives it.
    Elsewhere: nothing."""
    if _LIBC is not None:
        _LIBC.prctl(_PR_SET_PDEATHSIG, sig)


_HANDED_OUT: set[int] = set()  # ports this process has given its servers
_HANDED_OUT_LOCK = threading.Lock()


def free_port(host: str = "127.0.0.1") -> int:
    """A TCP port free on ``host`` now (the system's pick), for a server about to start; never
    one this process has handed out before. Servers started side by side (a pool's threads)
    could otherwise get the same port, released by the first before its server bound it: the
    second server then fails to bind, and a probe of its URL is answered by the first."""
    with _HANDED_OUT_LOCK:
        while True:
            with socket.socket() as s:
                s.bind((host, 0))
                port = int(s.getsockname()[1])
            if port not in _HANDED_OUT:
                _HANDED_OUT.add(port)
                return port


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
) -> None:
    """Poll ``answers()`` every ``poll`` seconds until it is true. :class:`StartError` when
    ``process`` exits first, or when ``timeout`` seconds pass (the process is then stopped,
    not left running behind a caller that gave up on it); its message names ``what`` and the
    log at ``log_path``, and quotes the log's end."""
    deadline = time.monotonic() + timeout
    while True:
        code = process.poll()
        if code is not None:
            why = f"{what} exited with {code} before it answered"
            break
        if answers():
            return
        if time.monotonic() > deadline:
            stop(process, stop_timeout)
            why = f"{what} was not ready after {timeout:g} s (stopped)"
            break
        time.sleep(poll)
    if log_path is None:
        raise StartError(why)
    raise StartError(f"{why}; the end of its log {log_path}:\n{log_tail(log_path)}")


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
        :attr:`startup_timeout`)."""
        self.proc = start(
            self.command(),
            self.log_path,
            stdout=self.stdout,
            env=self.environment(),
            cwd=self.cwd,
            end_with_parent=self.end_with_parent,
        )
        wait_until(
            self.answers,
            self.proc,
            what=self.what,
            timeout=self.startup_timeout if timeout is None else timeout,
            log_path=self.log_path,
            poll=self.poll,
            stop_timeout=self.stop_timeout,
        )
        return self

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
