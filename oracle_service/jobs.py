"""``/label`` jobs: persisted, resumable dataset labeling.

A job is a list of observations to label with one backend (or the current chain). It lives in
``<cache dir>/jobs.sqlite3``: one row per job, one per item, each item ``pending``, ``done``
(with its action, label and source) or ``failed``. ``POST /label`` writes the job and returns;
a background task answers the pending items, at most ``ORACLE_LABEL_CONCURRENCY`` at a time,
and marks each one done as soon as it is answered, in its own transaction.

After a crash (SIGKILL included) the service resumes every job that was running when it starts.
Items already done are never asked again; an item whose LLM answer arrived just before the
crash is answered from the cache on resume (the chain writes every LLM answer to the cache
before it returns), so nothing is paid twice and no result is lost or written twice.

With ``"mode": "batch"`` the job's backend must be a link that offers a batch API
(:class:`~oracle_service.backends.batch.BatchLabeler`: ``claude``, the Message Batches API);
the runner hands it the pending items and the job's store as the sink of the batch's progress.
The batch id is stored with the job, so a restart polls the same batch instead of sending a new
one.
"""

from __future__ import annotations

import asyncio
import json
import logging
import sqlite3
import threading
import time
import uuid
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from oracle_service.backends.base import Answer
from oracle_service.backends.batch import BatchLabeler, BatchSink
from oracle_service.errors import BackendUnavailable, ConfigError
from oracle_service.schemas import Observation

if TYPE_CHECKING:
    from oracle_service.chain import AnswerChain

log = logging.getLogger(__name__)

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


@dataclass(frozen=True, slots=True)
class JobStatus:
    job_id: str
    state: str  # running | done | failed
    total: int
    done: int
    failed: int
    backend: str | None
    mode: str
    created: float
    finished: float | None
    error: str | None


class JobStore:
    FILENAME = "jobs.sqlite3"

    def __init__(self, directory: Path) -> None:
        directory = Path(directory)
        directory.mkdir(parents=True, exist_ok=True)
        self.path = directory / self.FILENAME
        self._lock = threading.Lock()
        self._db = sqlite3.connect(
            self.path, timeout=30.0, isolation_level=None, check_same_thread=False
        )
        self._db.execute("PRAGMA journal_mode=WAL")
        self._db.execute("PRAGMA synchronous=FULL")
        self._db.executescript(_SCHEMA)

    def _write(self, sql: str, params: tuple[Any, ...] = ()) -> None:
        with self._lock:
            self._db.execute(sql, params)

    def create(self, observations: list[Observation], backend: str | None, mode: str) -> str:
        job_id = uuid.uuid4().hex
        rows = [(job_id, i, o.model_dump_json()) for i, o in enumerate(observations)]
        with self._lock:
            self._db.execute("BEGIN IMMEDIATE")
            try:
                self._db.execute(
                    "INSERT INTO jobs (id, state, total, backend, mode, created) "
                    "VALUES (?, 'running', ?, ?, ?, ?)",
                    (job_id, len(rows), backend, mode, time.time()),
                )
                self._db.executemany(
                    "INSERT INTO items (job_id, idx, observation) VALUES (?, ?, ?)", rows
                )
            except BaseException:
                self._db.execute("ROLLBACK")
                raise
            self._db.execute("COMMIT")
        return job_id

    def running(self) -> list[str]:
        with self._lock:
            rows = self._db.execute("SELECT id FROM jobs WHERE state = 'running'").fetchall()
        return [r[0] for r in rows]

    def job(self, job_id: str) -> dict[str, Any] | None:
        with self._lock:
            row = self._db.execute(
                "SELECT id, state, total, backend, mode, created, finished, error, batch_id "
                "FROM jobs WHERE id = ?",
                (job_id,),
            ).fetchone()
        if row is None:
            return None
        keys = ("id", "state", "total", "backend", "mode", "created", "finished", "error")
        return {**dict(zip(keys, row[:8], strict=True)), "batch_id": row[8]}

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

    def pending(self, job_id: str) -> list[tuple[int, str]]:
        with self._lock:
            return self._db.execute(
                "SELECT idx, observation FROM items WHERE job_id = ? AND state = 'pending' "
                "ORDER BY idx",
                (job_id,),
            ).fetchall()

    def mark_done(self, job_id: str, idx: int, action: int, label: str, source: str) -> None:
        # "AND state = 'pending'": an item is written once, whatever happens around it.
        self._write(
            "UPDATE items SET state = 'done', action = ?, label = ?, source = ? "
            "WHERE job_id = ? AND idx = ? AND state = 'pending'",
            (action, label, source, job_id, idx),
        )

    def mark_failed(self, job_id: str, idx: int, detail: str) -> None:
        self._write(
            "UPDATE items SET state = 'failed', detail = ? "
            "WHERE job_id = ? AND idx = ? AND state = 'pending'",
            (detail[:500], job_id, idx),
        )

    def set_batch(self, job_id: str, batch_id: str) -> None:
        self._write("UPDATE jobs SET batch_id = ? WHERE id = ?", (batch_id, job_id))

    def finish(self, job_id: str, state: str, error: str | None = None) -> None:
        self._write(
            "UPDATE jobs SET state = ?, finished = ?, error = ? WHERE id = ?",
            (state, time.time(), error, job_id),
        )

    def results(self, job_id: str) -> Iterator[dict[str, Any]]:
        """Labeled items in index order, read in pages (a job may be large)."""
        last = -1
        while True:
            with self._lock:
                rows = self._db.execute(
                    "SELECT idx, action, label, source FROM items "
                    "WHERE job_id = ? AND state = 'done' AND idx > ? ORDER BY idx LIMIT 1000",
                    (job_id, last),
                ).fetchall()
            if not rows:
                return
            for idx, action, label, source in rows:
                yield {"index": idx, "action": action, "label": label, "source": source}
            last = rows[-1][0]

    def close(self) -> None:
        with self._lock:
            self._db.close()


class JobRunner:
    """Runs the jobs of a :class:`JobStore` in the service's event loop."""

    def __init__(
        self,
        store: JobStore,
        chain: AnswerChain,
        concurrency: int,
        batch_poll_interval: float = 30.0,  # [s] between polls of a Message Batch
    ) -> None:
        self.store = store
        self.chain = chain
        self.concurrency = concurrency
        self.batch_poll_interval = batch_poll_interval
        self._tasks: dict[str, asyncio.Task[None]] = {}

    def resume(self) -> list[str]:
        jobs = self.store.running()
        for job_id in jobs:
            log.info("resuming label job %s", job_id)
            self.start(job_id)
        return jobs

    def _batch_labeler(self, backend: str | None) -> BatchLabeler:
        link = self.chain.links.get(backend or "")
        if not isinstance(link, BatchLabeler):
            able = [
                name for name, other in self.chain.links.items() if isinstance(other, BatchLabeler)
            ]
            raise ConfigError(
                f"mode 'batch' needs a backend that offers a batch API ({', '.join(able) or 'none'}"
                f" in this service), not {backend!r}"
            )
        return link

    def submit(self, observations: list[Observation], backend: str | None, mode: str) -> str:
        if mode == "batch":
            self._batch_labeler(backend)
        job_id = self.store.create(observations, backend, mode)
        self.start(job_id)
        return job_id

    def start(self, job_id: str) -> None:
        task = asyncio.get_running_loop().create_task(self._run(job_id), name=f"label-{job_id}")
        self._tasks[job_id] = task
        task.add_done_callback(lambda _: self._tasks.pop(job_id, None))

    async def _run(self, job_id: str) -> None:
        job = self.store.job(job_id)
        if job is None:
            return
        try:
            if job["mode"] == "batch":
                await self._run_batch(job_id, job)
            else:
                await self._run_online(job_id, self._config_for(job["backend"]))
        except asyncio.CancelledError:
            raise  # shutting down: the job stays "running" and resumes at the next start
        except Exception as exc:
            log.exception("label job %s failed", job_id)
            self.store.finish(job_id, "failed", f"{type(exc).__name__}: {exc}")
            return
        self.store.finish(job_id, "done")
        status = self.store.status(job_id)
        if status is not None:
            log.info("label job %s done: %d labeled, %d failed", job_id, status.done, status.failed)

    def _config_for(self, backend: str | None) -> Any:
        from oracle_service.chain import ChainConfig

        current = self.chain.config
        if backend is None:
            return current
        # The cache serves the backend's own earlier answers; nothing else stands in for it.
        return ChainConfig(("cache", backend), current.surrogate_min_confidence)

    async def _run_batch(self, job_id: str, job: dict[str, Any]) -> None:
        labeler = self._batch_labeler(job["backend"])
        items = [
            (idx, Observation.model_validate_json(raw)) for idx, raw in self.store.pending(job_id)
        ]
        await labeler.label_batch(
            items,
            _JobBatch(self.store, job_id, job["batch_id"]),
            cache=self.chain.cache,
            poll_interval=self.batch_poll_interval,
        )

    async def _run_online(self, job_id: str, config: Any) -> None:
        limit = asyncio.Semaphore(self.concurrency)

        async def one(idx: int, raw: str) -> None:
            async with limit:
                await self.label_one(job_id, idx, Observation.model_validate_json(raw), config)

        await asyncio.gather(*(one(idx, raw) for idx, raw in self.store.pending(job_id)))

    async def label_one(self, job_id: str, idx: int, observation: Observation, config: Any) -> None:
        try:
            rec = await self.chain.recommend(observation, config)
        except BackendUnavailable as exc:
            self.store.mark_failed(job_id, idx, str(exc))
            return
        self.store.mark_done(job_id, idx, rec.action, rec.label, rec.source)

    async def aclose(self) -> None:
        tasks = list(self._tasks.values())
        for task in tasks:
            task.cancel()
        await asyncio.gather(*tasks, return_exceptions=True)
        self.store.close()


class _JobBatch(BatchSink):
    """A job's store as the sink of its batch."""

    def __init__(self, store: JobStore, job_id: str, batch_id: str | None) -> None:
        self.store, self.job_id, self.batch_id = store, job_id, batch_id

    async def sent(self, batch_id: str) -> None:
        self.store.set_batch(self.job_id, batch_id)
        self.batch_id = batch_id

    async def done(self, items: list[tuple[int, Answer]]) -> None:
        for idx, answer in items:
            self.store.mark_done(
                self.job_id, idx, int(answer.action), answer.action.name, answer.source
            )

    async def failed(self, items: list[tuple[int, str]]) -> None:
        for idx, reason in items:
            self.store.mark_failed(self.job_id, idx, reason)


def dump_results(store: JobStore, job_id: str) -> Iterator[bytes]:
    for record in store.results(job_id):
        yield (json.dumps(record, separators=(",", ":")) + "\n").encode()
