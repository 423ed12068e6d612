"""A full disk under the cache directory, recognised once for every store.

SQLite says ``database or disk is full`` (``SQLITE_FULL``); plain file writes raise ``OSError``
with ``ENOSPC`` (or ``EDQUOT``, a quota). The stores that must not lose a write (label jobs,
the budget ledger) turn both into :class:`~oracle_service.errors.StorageFull`, which the app
answers with 507; the stores whose writes are best effort (the answer cache, the distillation
log) keep answering and say so through a :class:`DiskFullNotice`, at most once a minute.

A write refused for want of space gives back what SQLite had written of it: the rolled-back
frames stay in the write-ahead log otherwise (a refused label job's 2.8 MB kept the volume full),
so :func:`immediate_transaction` truncates the log after such a refusal. :func:`needs_room`
refuses work that would not fit before it is accepted (a resumed job on a disk still full).
A refusal names no absolute path: it is an HTTP answer's body.
"""

from __future__ import annotations

import errno
import logging
import os
import sqlite3
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from oracle_service.errors import StorageFull

_FULL_ERRNOS = frozenset({errno.ENOSPC, errno.EDQUOT})


def without_paths(exc: BaseException) -> str:
    """``exc``'s message for an answer or a status: an OSError's reason without the file
    names it carries (the log has them)."""
    if isinstance(exc, OSError) and exc.strerror:
        return exc.strerror
    return str(exc)


def is_disk_full(exc: BaseException) -> bool:
    """Whether ``exc`` is a write refused for want of space."""
    if isinstance(exc, sqlite3.OperationalError):
        return "database or disk is full" in str(exc)
    return isinstance(exc, OSError) and exc.errno in _FULL_ERRNOS


FULL = "the disk under the cache directory is full"


@contextmanager
def needs_space(what: str, directory: Path) -> Iterator[None]:
    """Turn a full disk inside the block into :class:`StorageFull` naming ``what`` was lost
    (``directory``: where, for the log; the refusal says "the cache directory")."""
    try:
        yield
    except (sqlite3.OperationalError, OSError) as exc:
        if not is_disk_full(exc):
            raise
        raise StorageFull(
            f"{FULL}: could not write {what} ({without_paths(exc)}); free space there and retry"
        ) from exc


def free_bytes(directory: Path) -> int:
    """Bytes that an unprivileged writer may still use on the file system of ``directory``."""
    st = os.statvfs(directory)
    return st.f_bavail * st.f_frsize


def needs_room(what: str, directory: Path, needed: int) -> None:
    """Raise :class:`StorageFull` unless about ``needed`` bytes are free under ``directory``:
    work that could not be written is refused before it is accepted."""
    free = free_bytes(directory)
    if free < needed:
        raise StorageFull(
            f"{FULL}: {free / 1e6:.1f} MB free, {what} needs about {needed / 1e6:.1f} MB; "
            "free space there and retry"
        )


@contextmanager
def immediate_transaction(
    db: sqlite3.Connection,
    lock: threading.Lock,
    what: str,
    directory: Path,
    checkpoint_first: bool = False,
) -> Iterator[sqlite3.Connection]:
    """One ``BEGIN IMMEDIATE`` transaction on ``db`` (opened with ``isolation_level=None``),
    under ``lock``: committed at the end of the block, rolled back on any error; a full disk
    raises StorageFull naming ``what``, and nothing of the block is kept, not even in the
    write-ahead log. ``checkpoint_first`` (a big write): the log's committed frames are moved
    to the database before, without waiting for readers, so that a refusal leaves a log of
    nothing but its own frames, which truncating it then gives back whole (committed frames
    would first need room in the database, which the refused ones hold)."""
    with lock:
        if checkpoint_first:
            try:
                db.execute("PRAGMA wal_checkpoint(PASSIVE)")
            except sqlite3.Error:
                pass  # the transaction says what is wrong, if anything
        try:
            with needs_space(what, directory):
                db.execute("BEGIN IMMEDIATE")
                try:
                    yield db
                    db.execute("COMMIT")
                except BaseException:
                    if db.in_transaction:  # SQLite may have rolled back already
                        db.execute("ROLLBACK")
                    raise
        except StorageFull:
            _truncate_log(db)
            raise


def _truncate_log(db: sqlite3.Connection) -> None:
    """Give the disk back the frames a refused transaction left in the write-ahead log (what
    was committed before goes to the database first; a reader still on the log keeps it)."""
    try:
        db.execute("PRAGMA wal_checkpoint(TRUNCATE)")
    except sqlite3.Error as exc:  # the disk too full even for that: the next write tries again
        logging.getLogger(__name__).warning("could not truncate a write-ahead log: %s", exc)


class DiskFullNotice:
    """Counts best-effort writes lost to a full disk and logs them at most once per interval."""

    def __init__(self, what: str, logger: logging.Logger, interval: float = 60.0) -> None:
        self.what = what
        self.log = logger
        self.interval = interval  # [s] between two log lines
        self.lost = 0  # writes lost to a full disk, since the start
        self._logged_lost = 0
        self._last_log = -float("inf")

    def lost_write(self, exc: BaseException) -> None:
        self.lost += 1
        now = time.monotonic()
        if now - self._last_log < self.interval:
            return
        self._last_log = now
        since = self.lost - self._logged_lost
        self._logged_lost = self.lost
        self.log.error(
            "disk full: %s not written (%d lost since the last notice, %d in all; next notice in "
            "%.0fs at the earliest): %s",
            self.what,
            since,
            self.lost,
            self.interval,
            exc,
        )
