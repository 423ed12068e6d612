"""``/label`` jobs: persisted, resumable dataset labeling, run beside the hot routes.

A job is a list of observations to label with one backend (or the current chain), kept in a
:class:`~oracle_service.jobs.protocol.JobStore` and run as its
:class:`~oracle_service.jobs.protocol.Schedule` says (the embedded one: this process's jobs, resumed
at its start; the shared one: under a lease, :mod:`oracle_service.jobs.leases`). ``POST /label``
writes the job (off the event loop) and returns; a background task answers the pending items, at
most ``ORACLE_LABEL_CONCURRENCY`` at a time.

A job never stalls the hot routes. A job whose links are the cache and the heuristic alone is
answered by the :class:`~oracle_service.jobs.worker.LabelWorker` process, a page at a time (a
big ``POST /label`` body is validated there too); the loop only hands pages over and writes
their results. Any other job is answered in the event loop (the chain is async): its items are
read from the store in pages and their results written in transactions of up to
:data:`FLUSH_ITEMS` items (or every :data:`FLUSH_SECONDS`), both in a thread, and the answering
gives the loop back whenever the label work of one loop turn has taken :data:`TURN_BUDGET` (a
:class:`Pacer` shared by all jobs), so a request waits at most about that long for label work;
the cache writes the answers from a task of its own, many to a transaction
(:class:`~oracle_service.cache.front.AnswerCache`). A job's progress is counted in a
thread. After a start, running jobs resume :data:`RESUME_DELAY` later, once the server is
serving.

After a crash (SIGKILL included) the service resumes every job that was running when it starts.
Items already written are never asked again; an item answered but not yet written is answered
again on resume, from the cache when an LLM answered it (the chain writes every LLM answer to
the cache before it returns), so nothing is paid twice and no result is lost or written twice.

A full disk ends a running job ``failed`` with the reason (kept in memory when the store cannot
write even that); ``POST /label/{job_id}/resume`` (:meth:`JobRunner.resume_job`) sets it going
again once there is space, with its done items kept.

With ``"mode": "batch"`` the job's backend must be a link that offers a batch API
(:class:`~oracle_service.links.batch.BatchLabeler`: ``claude``, the Message Batches API);
the runner hands it the pending items and the job's store as the sink of the batch's progress.
The batch id is stored with the job, so a restart polls the same batch instead of sending a new
one.

With ``ORACLE_STORE`` the jobs live in Redis and each runs under a lease, on one replica at a
time: :mod:`oracle_service.jobs.leases`.
"""

from __future__ import annotations

import asyncio
import dataclasses
import json
import logging
import time
from collections import Counter
from collections.abc import AsyncIterator
from typing import TYPE_CHECKING

from oracle_service.contract.body import OFF_LOOP_BYTES
from oracle_service.contract.schemas import Observation
from oracle_service.errors import BackendUnavailable, ConfigError, StorageFull
from oracle_service.jobs.protocol import Done, Failed, JobRecord, JobStatus, JobStore, Schedule
from oracle_service.jobs.schedule import OwnJobs
from oracle_service.jobs.worker import LabelWorker, ParsedLabel, parse_label, runs_in_worker
from oracle_service.links.base import Answer
from oracle_service.links.batch import BatchLabeler, BatchSink

if TYPE_CHECKING:
    from oracle_service.domain.chain import AnswerChain, ChainConfig

__all__ = ["JobRunner", "Pacer", "dump_results"]

log = logging.getLogger(__name__)

TURN_BUDGET = 0.001  # [s] of label work per event-loop turn, for all jobs together
PAGE = 256  # items read from the store at once
FLUSH_ITEMS = 256  # results written in one transaction...
FLUSH_SECONDS = 0.25  # [s] ...or at least this often
RESUME_DELAY = 1.0  # [s] after the start before running jobs resume


class Pacer:
    """Bounds the work that label jobs do in one event-loop turn.

    Each job worker calls :meth:`tick` before each item: once the current turn's label work has
    taken ``budget``, every worker gives the loop back (``sleep(0)``) and the budget starts
    again at the next turn: each turn the loop also serves whatever else is waiting (requests,
    I/O), after at most one slice of label work.
    """

    def __init__(self, budget: float = TURN_BUDGET) -> None:
        self.budget = budget  # [s]
        self._turn_start = time.perf_counter()
        self._reset_due = False

    async def tick(self) -> None:
        if time.perf_counter() - self._turn_start < self.budget:
            return
        if not self._reset_due:  # runs first at the next turn, before the workers resume
            self._reset_due = True
            asyncio.get_running_loop().call_soon(self._new_turn)
        await asyncio.sleep(0)

    def _new_turn(self) -> None:
        self._turn_start = time.perf_counter()
        self._reset_due = False


class _Results:
    """A job's results not yet written, written in batches from a thread."""

    def __init__(self, store: JobStore, job_id: str) -> None:
        self.store, self.job_id = store, job_id
        self.done: list[Done] = []
        self.failed: list[Failed] = []
        self._last = time.monotonic()

    def due(self) -> bool:
        count = len(self.done) + len(self.failed)
        return count >= FLUSH_ITEMS or (count > 0 and time.monotonic() - self._last > FLUSH_SECONDS)

    def _take(self) -> tuple[list[Done], list[Failed]]:
        taken = self.done, self.failed
        self.done, self.failed = [], []
        self._last = time.monotonic()
        return taken

    async def flush(self) -> None:
        done, failed = self._take()
        if done or failed:
            await self.store.record(self.job_id, done, failed)


class JobRunner:
    """Runs the jobs of a :class:`JobStore` from the service's event loop (cache-and-heuristic
    jobs answered by ``worker``, the others in the loop), as its :class:`Schedule` says."""

    def __init__(
        self,
        store: JobStore,
        chain: AnswerChain,
        concurrency: int,
        batch_poll_interval: float = 30.0,  # [s] between polls of a Message Batch
        pacer: Pacer | None = None,
        worker: LabelWorker | None = None,
        schedule: Schedule | None = None,
    ) -> None:
        self.store = store
        self.schedule: Schedule = schedule or OwnJobs(store)
        #: Errors that stop a job's task but leave the job running, to be taken up again (a
        #: shared store that is unreachable).
        self.retry_later = self.schedule.retry_later
        self.chain = chain
        self.concurrency = concurrency
        self.batch_poll_interval = batch_poll_interval
        self.pacer = pacer or Pacer()
        self.worker = worker  # answers the jobs whose links need only the CPU
        self._tasks: dict[str, asyncio.Task[None]] = {}
        #: jobs that ended while the store could not record it (a full disk): state, error
        self._unrecorded: dict[str, tuple[str, str | None]] = {}

    async def resume(self, delay: float = RESUME_DELAY) -> list[str]:
        """Take up the jobs this process runs, ``delay`` seconds from now (the server opens
        its port first); the ids started at once."""
        return await self.schedule.resume(self, delay)

    def runs(self, job_id: str) -> bool:
        return job_id in self._tasks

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

    async def parse(self, body: bytes) -> ParsedLabel:
        """A ``POST /label`` body, validated off the event loop when it is big: in the label
        worker's process where there is one, else in a thread."""
        if len(body) <= OFF_LOOP_BYTES:
            return parse_label(body)
        if self.worker is not None:
            return await self.worker.parse(body)
        return await asyncio.to_thread(parse_label, body)

    async def submit(self, job: ParsedLabel) -> str:
        """Store a job (raises StorageFull when the disk is full) and start it; a backend that
        cannot answer here (not configured: no key, no model) is refused first, ConfigError."""
        if job.mode == "batch":
            self._batch_labeler(job.backend)
        link = self.chain.links.get(job.backend or "")
        if link is not None and not link.available:
            raise ConfigError(f"backend {job.backend!r} cannot label here: {link.status().detail}")
        with self.schedule.answering():
            job_id = await self.store.create(job.items, job.backend, job.mode)
        self.start(job_id)
        return job_id

    async def status(self, job_id: str) -> JobStatus | None:
        """The job's progress."""
        with self.schedule.answering():
            status = await self.store.status(job_id)
        unrecorded = self._unrecorded.get(job_id)
        if status is None or unrecorded is None:
            return status
        state, error = unrecorded
        return dataclasses.replace(status, state=state, error=error)

    async def resume_job(self, job_id: str) -> JobStatus | None:
        """Set a failed job going again (its done items stay done). None if there is no such
        job; raises ConfigError if it is not failed, StorageFull if the disk is still full."""
        status = await self.status(job_id)
        if status is None:
            return None
        if status.state != "failed" or job_id in self._tasks:
            raise ConfigError(f"label job {job_id} is {status.state}; only a failed job resumes")
        if job_id in self._unrecorded:  # the store never heard it ended: it is still running
            # Only the files' store cannot record an end (a full disk): room for the rest first.
            await self.store.check_room(job_id)
            self._unrecorded.pop(job_id)
        else:
            with self.schedule.answering():
                reopened = await self.store.reopen(job_id)
            if not reopened:
                raise ConfigError(f"label job {job_id} is no longer failed")
        log.info("label job %s resumed on request", job_id)
        self.start(job_id)
        return await self.status(job_id)

    def start(self, job_id: str, delay: float = 0.0) -> None:
        task = asyncio.get_running_loop().create_task(
            self._run(job_id, delay), name=f"label-{job_id}"
        )
        self._tasks[job_id] = task
        task.add_done_callback(lambda t: self._forget(job_id, t))

    def _forget(self, job_id: str, task: asyncio.Task[None]) -> None:
        if self._tasks.get(job_id) is task:  # not a later task of the same job
            del self._tasks[job_id]

    async def _run(self, job_id: str, delay: float) -> None:
        if delay > 0:
            await asyncio.sleep(delay)
        await self.schedule.run(job_id, lambda: self._run_job(job_id))

    async def _run_job(self, job_id: str) -> None:
        try:
            job = await self.store.job(job_id)
        except self.retry_later as exc:
            log.warning("label job %s not read, to be taken up again: %s", job_id, exc)
            return
        if job is None or job["state"] != "running":
            return  # ended since it was listed
        try:
            if job["mode"] == "batch":
                await self._run_batch(job_id, job)
            else:
                await self._run_online(job_id, self._config_for(job["backend"]))
        except asyncio.CancelledError:
            raise  # shutting down: the job stays "running" and resumes at the next start
        except self.retry_later as exc:  # the job stays "running"; it is taken up again
            log.warning("label job %s stopped, to be taken up again: %s", job_id, exc)
            return
        except StorageFull as exc:
            log.error("label job %s failed: %s", job_id, exc)
            await self._end(job_id, "failed", f"StorageFull: {exc}")
            return
        except Exception as exc:
            log.exception("label job %s failed", job_id)
            await self._end(job_id, "failed", f"{type(exc).__name__}: {exc}")
            return
        try:
            await self._end(job_id, "done")
            status = await self.store.status(job_id)
        except self.retry_later as exc:  # its next run finds nothing pending and ends it
            log.warning("label job %s done but its end not recorded yet: %s", job_id, exc)
            return
        if status is not None:
            log.info("label job %s done: %d labeled, %d failed", job_id, status.done, status.failed)

    async def _end(self, job_id: str, state: str, error: str | None = None) -> None:
        try:
            await self.store.finish(job_id, state, error)
        except StorageFull as exc:  # GET /label says so; the store resumes it at the next start
            log.error(
                "label job %s ended %s but the store cannot record it: %s", job_id, state, exc
            )
            self._unrecorded[job_id] = (state, error)

    def _config_for(self, backend: str | None) -> ChainConfig:
        from oracle_service.domain.chain import ChainConfig

        current = self.chain.synchronous()  # a label is the teacher's answer, never a stand-in
        if backend is None:
            return current
        # The cache serves the backend's own earlier answers; nothing else stands in for it.
        return ChainConfig(("cache", backend), current.surrogate_min_confidence)

    async def _run_batch(self, job_id: str, job: JobRecord) -> None:
        labeler = self._batch_labeler(job["backend"])
        pending = await self.store.pending(job_id)
        await labeler.label_batch(
            [(idx, Observation.model_validate_json(raw)) for idx, raw in pending],
            _JobBatch(self.store, job_id, job["batch_id"]),
            cache=self.chain.cache,
            poll_interval=self.batch_poll_interval,
        )

    async def _run_online(self, job_id: str, config: ChainConfig) -> None:
        if self.worker is not None and runs_in_worker(config):
            await self._run_in_worker(job_id, config, self.worker)
            return
        queue: asyncio.Queue[tuple[int, str] | None] = asyncio.Queue(maxsize=PAGE)
        results = _Results(self.store, job_id)

        async def feed() -> None:
            last = -1
            while page := await self.store.pending(job_id, last, PAGE):
                for item in page:
                    await queue.put(item)
                last = page[-1][0]
            for _ in range(self.concurrency):
                await queue.put(None)

        async def work() -> None:
            while True:
                await self.pacer.tick()
                item = await queue.get()
                if item is None:
                    return
                idx, raw = item
                try:
                    rec = await self.chain.recommend(Observation.model_validate_json(raw), config)
                except BackendUnavailable as exc:
                    results.failed.append((idx, str(exc)))
                else:
                    results.done.append((idx, rec.action, rec.label, rec.source))
                if results.due():
                    await results.flush()

        try:
            async with asyncio.TaskGroup() as group:
                group.create_task(feed())
                for _ in range(self.concurrency):
                    group.create_task(work())
        except asyncio.CancelledError:
            lost: tuple[type[Exception], ...] = (StorageFull, *self.retry_later)
            try:  # keep what was answered (shielded: the shutdown does not cut it short)
                await asyncio.shield(results.flush())
            except lost as exc:  # those items are asked again at the next start
                log.error("label job %s: results lost at shutdown: %s", job_id, exc)
            raise
        except BaseExceptionGroup as group_error:  # the first fault is the job's
            raise group_error.exceptions[0] from None
        await results.flush()

    async def _run_in_worker(self, job_id: str, config: ChainConfig, worker: LabelWorker) -> None:
        """Pages answered by the worker process; each page's results are written (in a thread)
        while the worker answers the next one."""
        writing: asyncio.Future[None] | None = None
        last = -1
        try:
            while page := await self.store.pending(job_id, last, PAGE):
                rows = await worker.answer(config, page)
                if writing is not None:
                    await writing
                writing = asyncio.ensure_future(self.store.record(job_id, rows))
                for source, count in Counter(row[3] for row in rows).items():
                    self.chain.metrics.answered_elsewhere(source, count)
                last = page[-1][0]
        finally:
            if writing is not None:
                await writing

    async def aclose(self) -> None:
        await self.schedule.aclose()
        tasks = list(self._tasks.values())
        for task in tasks:
            task.cancel()
        await asyncio.gather(*tasks, return_exceptions=True)
        if self.worker is not None:
            self.worker.close()
        await self.store.aclose()


class _JobBatch(BatchSink):
    """A job's store as the sink of its batch."""

    def __init__(self, store: JobStore, job_id: str, batch_id: str | None) -> None:
        self.store, self.job_id, self.batch_id = store, job_id, batch_id

    async def sent(self, batch_id: str) -> None:
        await self.store.set_batch(self.job_id, batch_id)
        self.batch_id = batch_id

    async def done(self, items: list[tuple[int, Answer]]) -> None:
        rows = [(idx, int(a.action), a.action.name, a.source) for idx, a in items]
        await self.store.record(self.job_id, rows)

    async def failed(self, items: list[tuple[int, str]]) -> None:
        await self.store.record(self.job_id, [], items)


async def dump_results(store: JobStore, job_id: str) -> AsyncIterator[bytes]:
    async for record in store.results(job_id):
        yield (json.dumps(record, separators=(",", ":")) + "\n").encode()
