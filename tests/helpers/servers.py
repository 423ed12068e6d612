"""Real servers the tests start themselves: Debian's ``redis-server`` and ``nginx``.

``make test`` installs both (its ``servers-tool`` step). Each fixture starts its own server on a
free loopback port in the test's temporary directory and stops it afterwards, so tests never
share one. On a machine without the binary the test fails under CI (``CI=true``: the install
step is broken) and is skipped elsewhere, saying what to install.
"""

from __future__ import annotations

import os
import shutil
import signal
import socket
from collections.abc import Iterator
from pathlib import Path

import pytest

from benchmarks._servers import RedisProcess


def free_port() -> int:
    """A loopback port free at the moment of asking."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def need_binary(name: str, *extra: str) -> str:
    """The path of ``name`` (looked up on PATH and in ``extra`` directories), or skip/fail."""
    found = shutil.which(name) or next(
        (str(Path(d) / name) for d in extra if (Path(d) / name).exists()), None
    )
    if found is None:
        why = f"{name} is not installed (Debian: apt-get install {name}; `make test` does it)"
        if os.environ.get("CI"):
            pytest.fail(why)
        pytest.skip(why)
    return found


class RedisServer(RedisProcess):
    """The benchmarks' ``redis-server`` (append-only file fsynced on every write, as compose),
    found or skipped/failed by :func:`need_binary`, and killable for the tests that own it."""

    def __init__(self, directory: Path) -> None:
        super().__init__(directory, need_binary("redis-server", "/usr/sbin", "/usr/bin"))

    def kill(self) -> None:
        """SIGKILL: what the append-only file holds is all that survives."""
        if self.proc is not None and self.proc.poll() is None:
            self.proc.send_signal(signal.SIGKILL)
            self.proc.wait(10)

    def restart(self) -> RedisServer:
        """Start again on the same port and directory (the append-only file is replayed)."""
        self.stop()
        self.start()
        return self


@pytest.fixture
def redis_server(tmp_path: Path) -> Iterator[RedisServer]:
    """A fresh redis-server of this test's own; stopped at the end."""
    server = RedisServer(tmp_path / "redis").start()
    try:
        yield server
    finally:
        server.stop()
