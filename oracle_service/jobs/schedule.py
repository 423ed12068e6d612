"""The embedded schedule: a process runs the jobs of its own cache directory, resumed at start.

:class:`OwnJobs` satisfies :class:`~oracle_service.jobs.protocol.Schedule`. After a crash
(SIGKILL included) the service resumes every job that was running when it starts; items already
written are never asked again. A job's body runs in one task of the process at a time: a run of
a job whose body runs already returns at once (as the shared schedule's does, whose lease is
held), so two tasks never answer the same items.
"""

from __future__ import annotations

import contextlib
import logging
from collections.abc import Awaitable, Callable
from contextlib import AbstractContextManager

from oracle_service.jobs.protocol import JobStarter, JobStore

log = logging.getLogger(__name__)


class OwnJobs:
    """Every running job of the store is this process's to run."""

    retry_later: tuple[type[Exception], ...] = ()

    def __init__(self, store: JobStore) -> None:
        self.store = store
        self._running: set[str] = set()  # the jobs whose body runs now

    async def resume(self, runner: JobStarter, delay: float) -> list[str]:
        jobs = await self.store.running()
        for job_id in jobs:
            log.info("resuming label job %s in %.1fs", job_id, delay)
            runner.start(job_id, delay)
        return jobs

    async def run(self, job_id: str, body: Callable[[], Awaitable[None]]) -> None:
        """``body``, unless a body of ``job_id`` runs already in this process."""
        if job_id in self._running:
            return
        self._running.add(job_id)
        try:
            await body()
        finally:
            self._running.discard(job_id)

    def answering(self) -> AbstractContextManager[None]:
        return contextlib.nullcontext()

    async def aclose(self) -> None:
        """Nothing to stop."""
