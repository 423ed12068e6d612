"""Which process made a record in a shared directory, and whether it still runs.

A process id does not name a process for long: the oracle is PID 1 in its container after every
restart, and two containers that share a cache volume both see themselves as PID 1, so "the
reservation of pid 1" says nothing about who holds it (issue 27: reservations of a killed
oracle were kept forever by its successor, PID 1 again). An :class:`Owner` is a random start
nonce, made once per opening, and a file ``<directory>/<nonce>.lock`` on which it holds an
exclusive ``flock`` for as long as it lives. The kernel drops the lock when the process ends,
however it ends (SIGKILL included), so any process on the host, in any PID namespace, asks
whether a nonce is still alive by trying to take its lock (:meth:`Owner.alive`).

The file appears under its ``.lock`` name only once it is locked (it is made and locked under a
temporary name, then renamed), so a process that just started is never taken for a dead one.
A dead owner's file is removed by whoever settles what it left (:meth:`Owner.forget`) or, when it
left nothing, by the next opening in the directory (:meth:`Owner.sweep`). ``flock`` is per open
file: two owners in one process are told apart as well as two processes.
"""

from __future__ import annotations

import fcntl
import os
import re
import secrets
from pathlib import Path

_NONCE = re.compile(r"[0-9a-f]{32}")
SUFFIX = ".lock"


class Owner:
    """This opening's start nonce in ``directory``, held alive by a lock until :meth:`close`."""

    def __init__(self, directory: Path) -> None:
        self.directory = Path(directory)
        self.directory.mkdir(parents=True, exist_ok=True)
        self.nonce = secrets.token_hex(16)
        hidden = self.directory / f".{self.nonce}.new"
        self._fd: int | None = os.open(hidden, os.O_CREAT | os.O_RDWR | os.O_CLOEXEC, 0o644)
        try:
            fcntl.flock(self._fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            os.rename(hidden, self._path(self.nonce))
        except BaseException:
            os.close(self._fd)
            hidden.unlink(missing_ok=True)
            raise

    def _path(self, nonce: str) -> Path:
        return self.directory / f"{nonce}{SUFFIX}"

    def alive(self, nonce: str) -> bool:
        """Whether the owner ``nonce`` still holds its lock (this one always does). A nonce
        that is not one (a damaged record) names no live process."""
        if nonce == self.nonce:
            return self._fd is not None
        if not _NONCE.fullmatch(nonce):
            return False
        try:
            fd = os.open(self._path(nonce), os.O_RDWR | os.O_CLOEXEC)
        except FileNotFoundError:
            return False  # removed by whoever found it dead
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            return True
        finally:
            os.close(fd)  # drops the lock if this call took it
        return False

    def forget(self, nonce: str) -> None:
        """Remove a dead owner's file (call once what it left is settled)."""
        if nonce != self.nonce and _NONCE.fullmatch(nonce) and not self.alive(nonce):
            self._path(nonce).unlink(missing_ok=True)

    def sweep(self) -> int:
        """Remove the files of every dead owner in the directory; how many there were."""
        names = (path.name.removesuffix(SUFFIX) for path in self.directory.glob(f"*{SUFFIX}"))
        dead = [n for n in names if _NONCE.fullmatch(n) and not self.alive(n)]
        for nonce in dead:
            self._path(nonce).unlink(missing_ok=True)
        return len(dead)

    def close(self) -> None:
        """Stop being alive: what this owner still holds is a dead process's from now on."""
        if self._fd is None:
            return
        self._path(self.nonce).unlink(missing_ok=True)
        os.close(self._fd)
        self._fd = None
