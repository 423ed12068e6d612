"""The contract of :class:`oracle_service.jobs.Schedule`, run on both schedules: the embedded
one (``OwnJobs``: a process runs the jobs of its own cache directory) and the shared one
(``LeasedJobs``: replicas on a real redis-server, one at a time per job, under a lease).

What both promise the runner: a job left running by a process that stopped is taken up by the
next one, once, and a finished job never; ``run`` runs a job's body, never twice at once (of
runs started together one runs it, the others return), and lets it run again once it has
returned; an error of the body that is no store's reaches the caller as it is, inside
``answering`` too; after ``aclose`` the schedule starts nothing more. How each decides who runs
a job (a lease, or the directory) is its own: ``test_redis_jobs.py`` tests the leases.
"""

from __future__ import annotations

import asyncio
import json
from collections.abc import Awaitable, Callable
from pathlib import Path
from typing import Any

import pytest

from oracle_service.jobs import JobStore, OwnJobs, Schedule, SqliteJobStore
from oracle_service.jobs.leases import LeasedJobs
from oracle_service.jobs.redis import RedisJobStore
from oracle_service.store.connection import RedisStore
from tests.helpers.stores import both_implementations

LEASE_S = 0.3  # the shared schedule looks for work every third of it
HELD_S = 30.0  # a lease held through a test


class Starter:
    """The runner's side of the schedule (``JobStarter``): what it was asked to start."""

    def __init__(self) -> None:
        self.started: list[str] = []

    def start(self, job_id: str, delay: float = 0.0) -> None:
        self.started.append(job_id)

    def runs(self, job_id: str) -> bool:
        return job_id in self.started


class Schedules:
    """Opens a job store and its schedule of one kind on one place: each is another process."""

    def __init__(self, kind: str, directory: Path, server: Any = None) -> None:
        self.kind, self.directory, self.server = kind, directory, server
        self.opened: list[tuple[JobStore, Schedule, RedisStore | None]] = []

    async def open(self, lease_s: float = LEASE_S) -> tuple[JobStore, Schedule]:
        redis = None
        store: JobStore
        schedule: Schedule
        if self.kind == "sqlite":
            store = SqliteJobStore(self.directory)
            schedule = OwnJobs(store)
        else:
            redis = RedisStore(self.server.url)
            shared = RedisJobStore(redis)
            store, schedule = shared, LeasedJobs(shared, lease_s=lease_s)
        self.opened.append((store, schedule, redis))
        return store, schedule

    async def close(self) -> None:
        for store, schedule, redis in self.opened:
            await schedule.aclose()
            await store.aclose()
            if redis is not None:
                await redis.aclose()
        self.opened.clear()

    def run(self, body: Callable[[Schedules], Awaitable[None]]) -> None:
        async def main() -> None:
            try:
                await body(self)
            finally:
                await self.close()

        asyncio.run(main())


schedules = both_implementations(
    "sqlite", lambda kind, tmp, server: Schedules(kind, tmp / "cache", server)
)


def items(n: int) -> list[str]:
    return [json.dumps({"env": "highway", "i": i}) for i in range(n)]


async def started_within(starter: Starter, seconds: float, count: int) -> None:
    for _ in range(int(seconds / 0.02)):
        if len(starter.started) >= count:
            return
        await asyncio.sleep(0.02)


def test_a_job_left_running_is_taken_up_once_and_a_finished_one_never(
    schedules: Schedules,
) -> None:
    async def body(schedules: Schedules) -> None:
        store, _ = await schedules.open()
        left = await store.create(items(3), "heuristic", "online")
        done = await store.create(items(2), "heuristic", "online")
        await store.finish(done, "done")
        await schedules.close()  # that process stops; the next one opens the same store

        _, schedule = await schedules.open()
        starter = Starter()
        at_once = await schedule.resume(starter, 0.0)
        await started_within(starter, 5.0, 1)
        await asyncio.sleep(3 * LEASE_S)  # several looks for work: none starts it again
        assert starter.started == [left]
        assert at_once in ([left], [])  # the embedded schedule says so at once, the shared later

    schedules.run(body)


def test_run_runs_the_body_and_again_once_it_has_returned(schedules: Schedules) -> None:
    async def body(schedules: Schedules) -> None:
        store, schedule = await schedules.open()
        job_id = await store.create(items(1), "heuristic", "online")
        ran: list[int] = []

        async def work() -> None:
            ran.append(len(ran))

        await asyncio.create_task(schedule.run(job_id, work))
        await asyncio.create_task(schedule.run(job_id, work))
        assert ran == [0, 1]

    schedules.run(body)


def test_runs_of_one_job_at_once_run_its_body_once(schedules: Schedules) -> None:
    """Exactness under concurrency: of many runs of one job started at once in a process (its
    runner's tasks; for the shared schedule, and another replica's too), one runs the body and
    the others return without running it; once it has returned the job may run again."""

    async def body(schedules: Schedules) -> None:
        # A lease no stall of a loaded box outlasts: a lost lease would let another run in.
        store, schedule = await schedules.open(lease_s=HELD_S)
        job_id = await store.create(items(1), "heuristic", "online")
        others = [schedule]
        if schedules.kind != "sqlite":  # a second replica on the same store
            others.append((await schedules.open(lease_s=HELD_S))[1])
        running, finish, ran = asyncio.Event(), asyncio.Event(), []

        async def work() -> None:
            ran.append(1)
            running.set()
            await finish.wait()  # the job's work, until every other run has returned

        first = asyncio.create_task(schedule.run(job_id, work))
        await running.wait()
        rest = [asyncio.create_task(s.run(job_id, work)) for s in others for _ in range(4)]
        async with asyncio.timeout(30):
            assert await asyncio.gather(*rest) == [None] * len(rest)  # returned, not run
        finish.set()
        assert await first is None and ran == [1]
        await asyncio.create_task(schedule.run(job_id, work))
        assert ran == [1, 1]

    schedules.run(body)


def test_an_error_of_the_body_reaches_the_caller_as_it_is(schedules: Schedules) -> None:
    async def body(schedules: Schedules) -> None:
        store, schedule = await schedules.open()
        job_id = await store.create(items(1), "heuristic", "online")

        async def broken() -> None:
            raise ValueError("not a store's error")

        with pytest.raises(ValueError, match="not a store's error"):
            await asyncio.create_task(schedule.run(job_id, broken))
        with pytest.raises(KeyError), schedule.answering():
            raise KeyError("a route's own error")
        assert schedule.retry_later == () or ValueError not in schedule.retry_later

    schedules.run(body)


def test_after_aclose_the_schedule_starts_nothing(schedules: Schedules) -> None:
    async def body(schedules: Schedules) -> None:
        store, schedule = await schedules.open()
        starter = Starter()
        await schedule.resume(starter, 0.0)
        await schedule.aclose()
        await store.create(items(1), "heuristic", "online")  # running, nobody's
        await asyncio.sleep(3 * LEASE_S)
        assert starter.started == []

    schedules.run(body)
