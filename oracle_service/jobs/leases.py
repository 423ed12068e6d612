"""Label jobs shared by replicas (``ORACLE_STORE=redis://...``): one replica at a time runs a
job, under a lease that it renews; a killed replica's jobs are taken over.

:class:`LeasedJobs` satisfies :class:`~oracle_service.jobs.protocol.Schedule`: the
:class:`~oracle_service.jobs.runner.JobRunner` runs the jobs of a
:class:`~oracle_service.jobs.redis.RedisJobStore` with it, and three things differ from the
embedded schedule (:class:`~oracle_service.jobs.schedule.OwnJobs`):

* **A job runs under a lease.** Before it runs a job a replica takes the job's lease key
  (``SET NX PX``, ``ORACLE_JOB_LEASE_S``) with its replica id (its
  :class:`~oracle_service.store.connection.RedisStore`'s, the one its ledger and locks carry); a
  task renews it every third of the lease. A replica that cannot renew (the key expired,
  someone else holds it, or Redis did not answer for a whole lease) stops working on the job
  at once, writing what it answered.
  On a clean shutdown the lease is given back, so another replica takes the job up at its next
  look rather than a lease later.
* **Every replica looks for work.** Instead of resuming its own jobs once at start, each
  replica looks every third of a lease (first :data:`~oracle_service.jobs.runner.RESUME_DELAY` after
  its start) for running jobs whose lease nobody holds, and takes them: a job whose replica was
  SIGKILLed is taken over at most about ``1⅓`` leases after the kill, by whichever replica
  comes first. ``POST /label`` on a replica takes the new job's lease itself, so the job starts
  there at once.
* **Redis unreachable stops the job's task, not the job**: the job stays ``running`` and is
  taken up again (by this replica or another) once its lease has expired and Redis answers.

Items already recorded are never asked again (the store records each at most once, wherever
it comes from); the items a killed replica had answered but not yet recorded are answered
again by its successor, from the answer cache where an LLM answered them (so at most the
items in flight at the kill, ``ORACLE_LABEL_CONCURRENCY``, are asked twice). A ``"mode":
"batch"`` job keeps its batch id in the job's hash: a successor polls the same Message Batch.
"""

from __future__ import annotations

import asyncio
import logging
import time
from collections.abc import Awaitable, Callable, Iterator
from contextlib import contextmanager
from typing import Any

from oracle_service.errors import BackendUnavailable, StoreUnavailable
from oracle_service.jobs.protocol import JobStarter
from oracle_service.jobs.redis import RedisJobStore
from oracle_service.store.connection import honour_cancel

log = logging.getLogger(__name__)

DEFAULT_LEASE_S = 10.0


def _redis_errors() -> tuple[type[Exception], ...]:
    """Redis away (the store's breaker says so), or a command it refused."""
    import redis

    return (StoreUnavailable, redis.RedisError)


class LeasedJobs:
    """Runs the shared jobs of a :class:`RedisJobStore`, each under a lease."""

    def __init__(
        self, store: RedisJobStore, *, lease_s: float = DEFAULT_LEASE_S, replica: str | None = None
    ) -> None:
        if lease_s <= 0:
            raise ValueError(f"a job lease must be positive, got {lease_s}")
        self.store = store
        self.retry_later = _redis_errors()
        self.lease_s = lease_s
        self.replica = replica or store.redis_store.replica
        self._scanner: asyncio.Task[None] | None = None
        self._lost: set[str] = set()  # jobs whose lease this replica lost while running them
        self._unreachable = False  # said once until Redis answers again

    @property
    def _ttl_ms(self) -> int:
        return max(int(self.lease_s * 1000), 1)

    async def resume(self, runner: JobStarter, delay: float) -> list[str]:
        """Start looking for jobs to run, ``delay`` seconds from now and then every third of a
        lease. Returns nothing: jobs are taken as they are found (their ids are logged)."""
        if self._scanner is None:
            self._scanner = asyncio.get_running_loop().create_task(
                self._scan(runner, delay), name="label-job-scan"
            )
        return []

    async def scan_once(self, runner: JobStarter) -> list[str]:
        """Start every running job that no task of this replica runs; those the lease of
        which is free are taken (the others' tasks end at once). Their ids."""
        jobs = await self.store.running()
        started = [job_id for job_id in jobs if not runner.runs(job_id)]
        for job_id in started:
            runner.start(job_id)
        return started

    async def _scan(self, runner: JobStarter, delay: float) -> None:
        if delay > 0:
            await asyncio.sleep(delay)
        while True:
            try:
                await self.scan_once(runner)
            except self.retry_later as exc:
                honour_cancel()  # aclose's cancel, turned into a Redis error by the client
                self._say_unreachable(exc)
            else:
                self._unreachable = False
            honour_cancel()
            await asyncio.sleep(self.lease_s / 3)

    def _say_unreachable(self, exc: Exception) -> None:
        if not self._unreachable and not isinstance(exc, StoreUnavailable):  # (said by the store)
            log.error("label jobs: the Redis store does not answer (retrying): %s", exc)
            self._unreachable = True

    @contextmanager
    def answering(self) -> Iterator[None]:
        """Redis unreachable on a route: 503 with ``Retry-After`` (never a 500)."""
        try:
            yield
        except self.retry_later as exc:
            raise BackendUnavailable(
                f"the label job store (Redis, ORACLE_STORE) does not answer: {exc}"
            ) from exc

    async def run(self, job_id: str, body: Callable[[], Awaitable[None]]) -> None:
        """``body`` under the job's lease, if this replica takes it; a lost lease stops it."""
        try:
            if not await self.store.acquire(job_id, self.replica, self._ttl_ms):
                return  # another replica runs it
        except self.retry_later as exc:
            self._say_unreachable(exc)
            return
        me = asyncio.current_task()
        if me is None:  # only a coroutine outside any task; the runner always starts one
            raise RuntimeError("a label job must run in an asyncio task (its lease cancels it)")
        keeper = asyncio.get_running_loop().create_task(self._keep_lease(job_id, me))
        try:
            log.info("label job %s: lease taken by %s", job_id, self.replica)
            # A job's holder writes its end before it gives the lease back: read under the
            # lease (the body does), a job no longer running (it ended since it was listed)
            # stays ended.
            await body()
        except asyncio.CancelledError:
            if job_id in self._lost and me.uncancel() == 0:
                return  # the lease is lost: another replica runs the job now
            raise
        except self.retry_later as exc:  # the job's end was not written: it is taken up again
            log.warning("label job %s stopped, to be taken up again: %s", job_id, exc)
        finally:
            self._lost.discard(job_id)
            keeper.cancel()
            await asyncio.gather(keeper, return_exceptions=True)
            try:
                await self.store.release(job_id, self.replica)
            except self.retry_later:
                pass  # it expires by itself

    async def _keep_lease(self, job_id: str, task: asyncio.Task[Any]) -> None:
        """Renew the lease every third of it; cancel ``task`` when it is lost or cannot be
        renewed before it would expire."""
        held_until = time.monotonic() + self.lease_s
        while True:
            await asyncio.sleep(self.lease_s / 3)
            asked_at = time.monotonic()
            try:
                held = await self.store.renew(job_id, self.replica, self._ttl_ms)
            except self.retry_later as exc:
                honour_cancel()
                log.warning("label job %s: lease not renewed: %s", job_id, exc)
                if time.monotonic() < held_until:
                    continue  # Redis did not answer, but the lease still runs: try again
                held = False
            honour_cancel()
            if held:
                held_until = asked_at + self.lease_s
                continue
            log.warning("label job %s: %s lost its lease; it stops here", job_id, self.replica)
            self._lost.add(job_id)
            task.cancel()
            return

    async def aclose(self) -> None:
        """Stop looking for jobs (each job's task gives its lease back as it ends)."""
        if self._scanner is not None:
            self._scanner.cancel()
            await asyncio.gather(self._scanner, return_exceptions=True)
            self._scanner = None
