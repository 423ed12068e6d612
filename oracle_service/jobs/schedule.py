"""The embedded schedule: a process runs the jobs of its own cache directory, resumed at start.

:class:`OwnJobs` satisfies :class:`~oracle_service.jobs.protocol.Schedule`. After a crash
(SIGKILL included) the service resumes every job that was running when it starts; items already
written are never asked again.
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

    async def resume(self, runner: JobStarter, delay: float) -> list[str]:
        jobs = await self.store.running()
        for job_id in jobs:
            log.info("resuming label job %s in %.1fs", job_id, delay)
            runner.start(job_id, delay)
        return jobs

    async def run(self, job_id: str, body: Callable[[], Awaitable[None]]) -> None:
        await body()

    def answering(self) -> AbstractContextManager[None]:
        return contextlib.nullcontext()

    async def aclose(self) -> None:
        """Nothing to stop."""
