"""Where ``/label`` jobs live, and who runs them: the job store's protocol and the schedule's.

A job is a list of observations to label with one backend (or the current chain): one record
(``running``, ``done`` or ``failed``, with the error of a failed one and the id of its Message
Batch, if any) and its items, each ``pending``, ``done`` (with its action, label and source) or
``failed`` (with why). Item results are written many at once (:meth:`JobStore.record`), each
item at most once, whoever records it.

Two stores, each used through :class:`JobStore` alone:

* :class:`~oracle_service.jobs.embedded.SqliteJobStore`, ``jobs.sqlite3`` in the cache
  directory: every method runs its transaction in a worker thread (a job may have many items;
  a commit may wait for the disk);
* :class:`~oracle_service.jobs.redis.RedisJobStore`, in the shared store (``ORACLE_STORE``):
  every method awaits Redis through the asyncio client. It also holds the leases that make one
  replica at a time run a job (beyond this protocol: only the shared schedule uses them).

Errors: the embedded store raises :class:`~oracle_service.errors.StorageFull` for a write the
disk has no room for (nothing of it kept) and from :meth:`JobStore.check_room`; the shared one
raises :class:`~oracle_service.errors.StoreUnavailable` while Redis is away (and never
StorageFull: its :meth:`JobStore.check_room` passes).

Who runs a job is the :class:`Schedule`'s: the embedded one resumes this process's running jobs
at its start (:class:`~oracle_service.jobs.schedule.OwnJobs`), the shared one runs a job under a
lease on one replica at a time and takes over those of replicas that died
(:class:`~oracle_service.jobs.leases.LeasedJobs`).
"""

from __future__ import annotations

from collections.abc import AsyncIterator, Awaitable, Callable, Sequence
from contextlib import AbstractContextManager
from dataclasses import dataclass
from typing import Protocol, TypedDict

#: (index, action, label, source) of an item labeled
Done = tuple[int, int, str, str]
#: (index, why) of an item that got no answer
Failed = tuple[int, str]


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


class JobRecord(TypedDict):
    """A job as stored, without its items."""

    id: str
    state: str
    total: int
    backend: str | None
    mode: str
    created: float
    finished: float | None
    error: str | None
    batch_id: str | None


class ItemResult(TypedDict):
    """A labeled item, as ``GET /label/{id}/results`` gives it."""

    index: int
    action: int
    label: str
    source: str


class JobStore(Protocol):
    """The label jobs of one cache directory, or of every replica on one Redis."""

    async def create(self, items: Sequence[str], backend: str | None, mode: str) -> str:
        """Store a job of ``items`` (validated observations as JSON text), running; its id."""
        ...

    async def running(self) -> list[str]:
        """The ids of the running jobs."""
        ...

    async def recent(self, limit: int) -> list[str]:
        """The ids of the ``limit`` jobs created last, newest first, and of every running job."""
        ...

    async def job(self, job_id: str) -> JobRecord | None: ...

    async def status(self, job_id: str) -> JobStatus | None: ...

    async def pending(self, job_id: str, after: int = -1, limit: int = -1) -> list[tuple[int, str]]:
        """``(index, observation JSON)`` of pending items past index ``after``, in order; at
        most ``limit`` of them (all when negative)."""
        ...

    async def record(
        self, job_id: str, done: Sequence[Done] = (), failed: Sequence[Failed] = ()
    ) -> None:
        """Write the results of many items at once; an item already written keeps its first."""
        ...

    async def set_batch(self, job_id: str, batch_id: str) -> None:
        """Remember the id of the job's Message Batch (a restart polls it, sends no other)."""
        ...

    async def finish(self, job_id: str, state: str, error: str | None = None) -> None: ...

    async def check_room(self, job_id: str) -> None:
        """Raise StorageFull unless there is room for the rest of the job's results."""
        ...

    async def reopen(self, job_id: str) -> bool:
        """Set a failed job running again (its done items stay done); False if not failed."""
        ...

    def results(self, job_id: str) -> AsyncIterator[ItemResult]:
        """Labeled items in index order, read in pages (a job may be large)."""
        ...

    async def aclose(self) -> None: ...


class JobStarter(Protocol):
    """What a schedule needs of the runner."""

    def start(self, job_id: str, delay: float = 0.0) -> None:
        """Run ``job_id`` in a task of its own, ``delay`` seconds from now."""
        ...

    def runs(self, job_id: str) -> bool:
        """Whether a task of this process runs ``job_id`` now."""
        ...


class Schedule(Protocol):
    """Which process runs which job, and when."""

    #: Errors that stop a job's task but leave the job running, to be taken up again.
    retry_later: tuple[type[Exception], ...]

    async def resume(self, runner: JobStarter, delay: float) -> list[str]:
        """Start the jobs this process takes up (``delay`` seconds from now: the server opens
        its port first); the ids started at once."""
        ...

    async def run(self, job_id: str, body: Callable[[], Awaitable[None]]) -> None:
        """Run ``body`` (the job's work) if this process may run ``job_id`` now: never while a
        body of the same job runs (here, or for the shared schedule on any replica); such a run
        returns at once."""
        ...

    def answering(self) -> AbstractContextManager[None]:
        """Around a route's use of the store: a store away is a 503, never a 500."""
        ...

    async def aclose(self) -> None: ...
