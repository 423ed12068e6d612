"""A full disk under the cache directory, recognised once for every store.

SQLite says ``database or disk is full`` (``SQLITE_FULL``); plain file writes raise ``OSError``
with ``ENOSPC`` (or ``EDQUOT``, a quota). The stores that must not lose a write (label jobs,
the budget ledger) turn both into :class:`~oracle_service.errors.StorageFull`, which the app
answers with 507; the stores whose writes are best effort (the answer cache, the distillation
log) keep answering and say so through a :class:`DiskFullNotice`, at most once a minute.
"""

from __future__ import annotations

import errno
import logging
import sqlite3
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from oracle_service.errors import StorageFull

_FULL_ERRNOS = frozenset({errno.ENOSPC, errno.EDQUOT})


def is_disk_full(exc: BaseException) -> bool:
    """Whether ``exc`` is a write refused for want of space."""
    if isinstance(exc, sqlite3.OperationalError):
        return "database or disk is full" in str(exc)
    return isinstance(exc, OSError) and exc.errno in _FULL_ERRNOS


@contextmanager
def needs_space(what: str, directory: Path) -> Iterator[None]:
    """Turn a full disk inside the block into :class:`StorageFull` naming ``what`` was lost."""
    try:
        yield
    except (sqlite3.OperationalError, OSError) as exc:
        if not is_disk_full(exc):
            raise
        raise StorageFull(
            f"the disk under {directory} is full: could not write {what} ({exc}); "
            "free space there and retry"
        ) from exc


@contextmanager
def immediate_transaction(
    db: sqlite3.Connection, lock: threading.Lock, what: str, directory: Path
) -> Iterator[sqlite3.Connection]:
    """One ``BEGIN IMMEDIATE`` transaction on ``db`` (opened with ``isolation_level=None``),
    under ``lock``: committed at the end of the block, rolled back on any error; a full disk
    raises StorageFull naming ``what``, and nothing of the block is kept."""
    with lock, needs_space(what, directory):
        db.execute("BEGIN IMMEDIATE")
        try:
            yield db
            db.execute("COMMIT")
        except BaseException:
            if db.in_transaction:  # SQLite may have rolled back already
                db.execute("ROLLBACK")
            raise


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
