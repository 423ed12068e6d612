"""The embedded label job store: ``<cache dir>/jobs.sqlite3``.

:class:`SqliteJobStore` satisfies :class:`~oracle_service.jobs.protocol.JobStore`; each of its
methods runs one transaction in a worker thread (a job may have many items, and a commit may
wait for the disk), so none holds the event loop. One row per job and one per item; item
results are written in transactions of many items, each item at most once
(``AND state = 'pending'``), whatever happens around it. Every write that fails for want of
space raises :class:`~oracle_service.errors.StorageFull`, with nothing half-written kept (not
even in the write-ahead log), and a failed job is set running again
(:meth:`SqliteJobStore.reopen`) only when the disk has room for the rest of its results.
"""

from __future__ import annotations

import asyncio
import sqlite3
import threading
import time
import uuid
from collections.abc import AsyncIterator, Sequence
from contextlib import AbstractContextManager
from pathlib import Path

from oracle_service.jobs.protocol import Done, Failed, ItemResult, JobRecord, JobStatus
from oracle_service.storage import immediate_transaction, needs_room, needs_space

#: [bytes] free space a job's run needs beyond its results: the write-ahead log grows up to
#: SQLite's checkpoint threshold (1000 pages of 4 KiB) between two checkpoints.
LOG_ROOM = 1000 * 4096 + 65536
#: [bytes] an item's result, with room to spare (measured: 69 in the database, after a checkpoint).
RESULT_BYTES = 256

_SCHEMA = """
CREATE TABLE IF NOT EXISTS jobs (
    id TEXT PRIMARY KEY, state TEXT NOT NULL, total INTEGER NOT NULL, backend TEXT,
    mode TEXT NOT NULL, created REAL NOT NULL, finished REAL, error TEXT, batch_id TEXT
);
CREATE TABLE IF NOT EXISTS items (
    job_id TEXT NOT NULL, idx INTEGER NOT NULL, observation TEXT NOT NULL,
    state TEXT NOT NULL DEFAULT 'pending', action INTEGER, label TEXT, source TEXT, detail TEXT,
    PRIMARY KEY (job_id, idx)
);
"""


class _Files:
    """The synchronous store: one connection behind a lock, used from worker threads."""

    FILENAME = "jobs.sqlite3"

    def __init__(self, directory: Path) -> None:
        self.directory = Path(directory)
        self.directory.mkdir(parents=True, exist_ok=True)
        self.path = self.directory / self.FILENAME
        self._lock = threading.Lock()
        self._db = sqlite3.connect(
            self.path, timeout=30.0, isolation_level=None, check_same_thread=False
        )
        with needs_space("the label job store", self.directory):
            self._db.execute("PRAGMA journal_mode=WAL")
            self._db.execute("PRAGMA synchronous=FULL")
            # The write-ahead log goes back to empty after each checkpoint instead of keeping
            # the size of the largest job ever submitted.
            self._db.execute("PRAGMA journal_size_limit=0")
            self._db.executescript(_SCHEMA)

    def _transaction(
        self, what: str, checkpoint_first: bool = False
    ) -> AbstractContextManager[sqlite3.Connection]:
        return immediate_transaction(
            self._db, self._lock, what, self.directory, checkpoint_first=checkpoint_first
        )

    def create(self, items: Sequence[str], backend: str | None, mode: str) -> str:
        """Store a job of ``items`` (validated observations as JSON text); its id."""
        job_id = uuid.uuid4().hex
        rows = [(job_id, i, text) for i, text in enumerate(items)]
        with self._transaction(f"a label job of {len(rows)} items", checkpoint_first=True) as db:
            db.execute(
                "INSERT INTO jobs (id, state, total, backend, mode, created) "
                "VALUES (?, 'running', ?, ?, ?, ?)",
                (job_id, len(rows), backend, mode, time.time()),
            )
            db.executemany("INSERT INTO items (job_id, idx, observation) VALUES (?, ?, ?)", rows)
        return job_id

    def running(self) -> list[str]:
        with self._lock:
            rows = self._db.execute("SELECT id FROM jobs WHERE state = 'running'").fetchall()
        return [r[0] for r in rows]

    def recent(self, limit: int) -> list[str]:
        """The ids of the ``limit`` jobs created last, newest first, and of every running job."""
        with self._lock:
            rows = self._db.execute(
                "SELECT id FROM jobs WHERE id IN (SELECT id FROM jobs ORDER BY created DESC "
                "LIMIT ?) OR state = 'running' ORDER BY created DESC",
                (limit,),
            ).fetchall()
        return [r[0] for r in rows]

    def job(self, job_id: str) -> JobRecord | None:
        with self._lock:
            row = self._db.execute(
                "SELECT id, state, total, backend, mode, created, finished, error, batch_id "
                "FROM jobs WHERE id = ?",
                (job_id,),
            ).fetchone()
        if row is None:
            return None
        return JobRecord(
            id=row[0],
            state=row[1],
            total=row[2],
            backend=row[3],
            mode=row[4],
            created=row[5],
            finished=row[6],
            error=row[7],
            batch_id=row[8],
        )

    def status(self, job_id: str) -> JobStatus | None:
        job = self.job(job_id)
        if job is None:
            return None
        with self._lock:
            counts = dict(
                self._db.execute(
                    "SELECT state, COUNT(*) FROM items WHERE job_id = ? GROUP BY state", (job_id,)
                ).fetchall()
            )
        return JobStatus(
            job_id=job_id,
            state=job["state"],
            total=job["total"],
            done=counts.get("done", 0),
            failed=counts.get("failed", 0),
            backend=job["backend"],
            mode=job["mode"],
            created=job["created"],
            finished=job["finished"],
            error=job["error"],
        )

    def pending(self, job_id: str, after: int = -1, limit: int = -1) -> list[tuple[int, str]]:
        """``(index, observation JSON)`` of pending items past index ``after``, in order; at
        most ``limit`` of them (all when negative)."""
        with self._lock:
            rows: list[tuple[int, str]] = self._db.execute(
                "SELECT idx, observation FROM items WHERE job_id = ? AND state = 'pending' "
                "AND idx > ? ORDER BY idx LIMIT ?",
                (job_id, after, limit),
            ).fetchall()
        return rows

    def record(self, job_id: str, done: Sequence[Done] = (), failed: Sequence[Failed] = ()) -> None:
        """Write the results of many items in one transaction; an item already written keeps
        its first result."""
        with self._transaction(f"the results of {len(done) + len(failed)} items") as db:
            db.executemany(
                "UPDATE items SET state = 'done', action = ?, label = ?, source = ? "
                "WHERE job_id = ? AND idx = ? AND state = 'pending'",
                [(action, label, source, job_id, idx) for idx, action, label, source in done],
            )
            db.executemany(
                "UPDATE items SET state = 'failed', detail = ? "
                "WHERE job_id = ? AND idx = ? AND state = 'pending'",
                [(detail[:500], job_id, idx) for idx, detail in failed],
            )

    def set_batch(self, job_id: str, batch_id: str) -> None:
        with self._transaction("the id of a message batch") as db:
            db.execute("UPDATE jobs SET batch_id = ? WHERE id = ?", (batch_id, job_id))

    def finish(self, job_id: str, state: str, error: str | None = None) -> None:
        with self._transaction("the end of a label job") as db:
            db.execute(
                "UPDATE jobs SET state = ?, finished = ?, error = ? WHERE id = ?",
                (state, time.time(), error, job_id),
            )

    def check_room(self, job_id: str) -> None:
        """Raise StorageFull unless the disk has room for the rest of the job's results."""
        with self._lock:
            (pending,) = self._db.execute(
                "SELECT COUNT(*) FROM items WHERE job_id = ? AND state = 'pending'", (job_id,)
            ).fetchone()
        needs_room(
            f"the rest of label job {job_id} ({pending} items)",
            self.directory,
            LOG_ROOM + pending * RESULT_BYTES,
        )

    def reopen(self, job_id: str) -> bool:
        """Set a failed job running again (its done items stay done); False if not failed.
        Raises StorageFull, the job still failed, when the disk has no room for the rest."""
        self.check_room(job_id)
        with self._transaction("a resumed label job") as db:
            cursor = db.execute(
                "UPDATE jobs SET state = 'running', finished = NULL, error = NULL "
                "WHERE id = ? AND state = 'failed'",
                (job_id,),
            )
        return cursor.rowcount == 1

    def page(self, job_id: str, after: int) -> list[ItemResult]:
        """Up to 1000 labeled items past index ``after``, in index order."""
        with self._lock:
            rows = self._db.execute(
                "SELECT idx, action, label, source FROM items "
                "WHERE job_id = ? AND state = 'done' AND idx > ? ORDER BY idx LIMIT 1000",
                (job_id, after),
            ).fetchall()
        return [ItemResult(index=i, action=a, label=lb, source=s) for i, a, lb, s in rows]

    def close(self) -> None:
        with self._lock:
            self._db.close()


class SqliteJobStore:
    """Label jobs in ``jobs.sqlite3`` of the cache directory (a
    :class:`~oracle_service.jobs.protocol.JobStore`): each method's transaction runs in a worker
    thread, off the event loop."""

    def __init__(self, directory: Path) -> None:
        self._files = _Files(directory)
        self.path = self._files.path

    async def create(self, items: Sequence[str], backend: str | None, mode: str) -> str:
        return await asyncio.to_thread(self._files.create, items, backend, mode)

    async def running(self) -> list[str]:
        return await asyncio.to_thread(self._files.running)

    async def recent(self, limit: int) -> list[str]:
        return await asyncio.to_thread(self._files.recent, limit)

    async def job(self, job_id: str) -> JobRecord | None:
        return await asyncio.to_thread(self._files.job, job_id)

    async def status(self, job_id: str) -> JobStatus | None:
        return await asyncio.to_thread(self._files.status, job_id)

    async def pending(self, job_id: str, after: int = -1, limit: int = -1) -> list[tuple[int, str]]:
        return await asyncio.to_thread(self._files.pending, job_id, after, limit)

    async def record(
        self, job_id: str, done: Sequence[Done] = (), failed: Sequence[Failed] = ()
    ) -> None:
        await asyncio.to_thread(self._files.record, job_id, done, failed)

    async def set_batch(self, job_id: str, batch_id: str) -> None:
        await asyncio.to_thread(self._files.set_batch, job_id, batch_id)

    async def finish(self, job_id: str, state: str, error: str | None = None) -> None:
        await asyncio.to_thread(self._files.finish, job_id, state, error)

    async def check_room(self, job_id: str) -> None:
        await asyncio.to_thread(self._files.check_room, job_id)

    async def reopen(self, job_id: str) -> bool:
        return await asyncio.to_thread(self._files.reopen, job_id)

    async def results(self, job_id: str) -> AsyncIterator[ItemResult]:
        after = -1
        while page := await asyncio.to_thread(self._files.page, job_id, after):
            for item in page:
                yield item
            after = page[-1]["index"]

    async def aclose(self) -> None:
        self._files.close()
