"""The contract of :class:`oracle_service.jobs.JobStore`, run on both stores: ``jobs.sqlite3``
in the cache directory (``SqliteJobStore``, which had no test of its own) and a real
redis-server (``RedisJobStore``).

Return values (a job created, listed, paged, recorded, finished, reopened, its results in
pages), each item recorded at most once whoever records it and however many at once, errors
(unknown jobs, Redis away), and a restart: the process (a new handle) and, for Redis, the
server itself (its append-only file replayed).
"""

from __future__ import annotations

import asyncio
import json
from collections.abc import Awaitable, Callable
from pathlib import Path
from typing import Any

import pytest

from oracle_service.errors import StoreUnavailable
from oracle_service.jobs import JobStore, SqliteJobStore
from oracle_service.jobs.redis import RedisJobStore
from oracle_service.store.connection import RedisStore
from tests.helpers.stores import both_implementations


def items(n: int) -> list[str]:
    return [json.dumps({"env": "highway", "i": i}) for i in range(n)]


class Stores:
    """Opens job stores of one kind on one place; each is another process's handle."""

    def __init__(self, kind: str, directory: Path, server: Any = None) -> None:
        self.kind, self.directory, self.server = kind, directory, server
        self.opened: list[tuple[JobStore, RedisStore | None]] = []

    async def open(self, **options: Any) -> JobStore:
        redis = None
        store: JobStore
        if self.kind == "sqlite":
            store = SqliteJobStore(self.directory)
        else:
            redis = RedisStore(self.server.url, **options)
            store = RedisJobStore(redis)
        self.opened.append((store, redis))
        return store

    async def close(self) -> None:
        for store, redis in self.opened:
            await store.aclose()
            if redis is not None:
                await redis.aclose()
        self.opened.clear()

    async def restart(self) -> None:
        await self.close()
        if self.server is not None:
            self.server.restart()

    def run(self, body: Callable[[Stores], Awaitable[None]]) -> None:
        async def main() -> None:
            try:
                await body(self)
            finally:
                await self.close()

        asyncio.run(main())


stores = both_implementations(
    "sqlite", lambda kind, tmp, server: Stores(kind, tmp / "cache", server)
)


def test_a_job_is_stored_paged_recorded_finished_and_reopened(stores: Stores) -> None:
    async def body(stores: Stores) -> None:
        store, other = await stores.open(), await stores.open()
        job_id = await store.create(items(5), "heuristic", "online")
        assert await other.running() == [job_id] and await other.recent(10) == [job_id]
        job = await other.job(job_id)
        assert job is not None
        assert (job["id"], job["state"], job["total"], job["backend"], job["mode"]) == (
            job_id,
            "running",
            5,
            "heuristic",
            "online",
        )
        assert job["finished"] is None and job["error"] is None and job["batch_id"] is None
        assert [i for i, _ in await other.pending(job_id)] == [0, 1, 2, 3, 4]
        assert await other.pending(job_id, after=1, limit=2) == [(2, items(5)[2]), (3, items(5)[3])]
        await store.record(job_id, [(0, 1, "IDLE", "heuristic"), (2, 3, "FASTER", "cache")])
        await store.record(job_id, [], [(4, "no answer")])
        await store.record(job_id, [(0, 4, "SLOWER", "claude")])  # recorded already: kept
        status = await other.status(job_id)
        assert status is not None and (status.state, status.done, status.failed) == (
            "running",
            2,
            1,
        )
        assert [i for i, _ in await other.pending(job_id)] == [1, 3]
        await store.set_batch(job_id, "msgbatch_1")
        assert (await other.job(job_id) or {}).get("batch_id") == "msgbatch_1"
        assert await store.reopen(job_id) is False  # running, not failed
        await store.finish(job_id, "failed", "StorageFull: no room")
        assert await other.running() == []
        status = await other.status(job_id)
        assert status is not None and status.state == "failed" and status.finished is not None
        assert status.error == "StorageFull: no room"
        await store.check_room(job_id)  # room here (a tmp directory, or Redis)
        assert await store.reopen(job_id) is True
        status = await other.status(job_id)
        assert status is not None and (status.state, status.error, status.done) == (
            "running",
            None,
            2,
        )
        results = [r async for r in other.results(job_id)]
        assert results == [
            {"index": 0, "action": 1, "label": "IDLE", "source": "heuristic"},
            {"index": 2, "action": 3, "label": "FASTER", "source": "cache"},
        ]

    stores.run(body)


def test_unknown_jobs_are_none_and_results_come_in_pages_in_order(stores: Stores) -> None:
    async def body(stores: Stores) -> None:
        store = await stores.open()
        assert await store.job("nope") is None and await store.status("nope") is None
        job_id = await store.create(items(2500), None, "online")
        done = [(i, i % 5, "IDLE", "heuristic") for i in range(2499, -1, -2)]  # odd, backwards
        await store.record(job_id, done)
        results = [r["index"] async for r in store.results(job_id)]  # three pages of 1000
        assert results == list(range(1, 2500, 2))
        job = await store.job(job_id)
        assert job is not None and job["backend"] is None

    stores.run(body)


def test_each_item_is_recorded_once_whoever_records_it_at_once(stores: Stores) -> None:
    async def body(stores: Stores) -> None:
        handles = [await stores.open() for _ in range(2)]
        job_id = await handles[0].create(items(200), "heuristic", "online")

        async def record(h: int, start: int) -> None:  # overlapping ranges from two handles
            rows = [(i, h, f"by{h}", "heuristic") for i in range(start, start + 100)]
            await handles[h].record(job_id, rows)

        await asyncio.gather(*(record(n % 2, start) for n, start in enumerate(range(0, 101, 20))))
        status = await handles[1].status(job_id)
        assert status is not None and status.done == 200 and status.failed == 0
        results = [r async for r in handles[0].results(job_id)]
        assert [r["index"] for r in results] == list(range(200))  # each once

    stores.run(body)


def test_jobs_survive_a_restart(stores: Stores) -> None:
    async def body(stores: Stores) -> None:
        store = await stores.open()
        job_id = await store.create(items(10), "claude", "batch")
        await store.record(job_id, [(3, 2, "LANE_RIGHT", "claude")])
        await store.set_batch(job_id, "msgbatch_9")
        await stores.restart()
        again = await stores.open()
        assert await again.running() == [job_id]
        status = await again.status(job_id)
        assert status is not None and (status.done, status.total, status.mode) == (1, 10, "batch")
        assert (await again.job(job_id) or {}).get("batch_id") == "msgbatch_9"
        assert len(await again.pending(job_id)) == 9

    stores.run(body)


@pytest.mark.slow  # a redis-server
def test_redis_away_is_store_unavailable(tmp_path: Path, redis_server: Any) -> None:
    async def body() -> None:
        stores = Stores("redis", tmp_path, redis_server)
        try:
            store = await stores.open(retry_interval=0.1)
            job_id = await store.create(items(3), None, "online")
            redis_server.kill()
            with pytest.raises(StoreUnavailable):
                await store.status(job_id)
            with pytest.raises(StoreUnavailable):
                await store.running()
            with pytest.raises(StoreUnavailable):
                await store.record(job_id, [(0, 1, "IDLE", "heuristic")])
            await store.record(job_id, [])  # nothing to record: nothing sent, no error
        finally:
            await stores.close()

    asyncio.run(body())
