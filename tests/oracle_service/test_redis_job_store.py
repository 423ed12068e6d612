"""What only the Redis job store has, beyond the contract both job stores keep
(``tests/oracle_service/contracts/test_job_store.py``): leases (expiry, takeover, renewal by the
holder only) and a job invisible until it is written whole."""

from __future__ import annotations

import asyncio
import json
from collections.abc import Awaitable, Callable

import pytest

from oracle_service.jobs.redis import RedisJobStore
from oracle_service.store.connection import RedisStore

pytestmark = pytest.mark.integration


def items(n: int) -> list[str]:
    return [json.dumps({"n": i}) for i in range(n)]


def with_stores(url: str, n: int, body: Callable[..., Awaitable[None]]) -> None:
    """``body(*stores)``: ``n`` job stores, each on a connection of its own (a replica's)."""

    async def main() -> None:
        stores = [RedisJobStore(RedisStore(url)) for _ in range(n)]
        try:
            await body(*stores)
        finally:
            for store in stores:
                await store.redis_store.aclose()

    asyncio.run(main())


def test_a_lease_is_held_by_one_expires_and_is_taken_over(redis_server):
    async def body(store: RedisJobStore) -> None:
        job_id = await store.create(items(3), None, "online")
        assert await store.acquire(job_id, "replica-a", 300)
        assert not await store.acquire(job_id, "replica-b", 300)  # held
        assert not await store.acquire(job_id, "replica-a", 300)  # not taken twice
        assert await store.holder(job_id) == "replica-a"
        assert await store.renew(job_id, "replica-a", 300)
        assert not await store.renew(job_id, "replica-b", 300)  # only the holder renews
        await store.release(job_id, "replica-b")  # nor releases
        assert await store.holder(job_id) == "replica-a"
        loop = asyncio.get_running_loop()
        deadline = loop.time() + 5
        while await store.holder(job_id) is not None:  # a stops renewing: the lease expires
            assert loop.time() < deadline
            await asyncio.sleep(0.05)
        assert not await store.renew(job_id, "replica-a", 300)  # too late for a
        assert await store.acquire(job_id, "replica-b", 5000)  # b takes over
        assert await store.holder(job_id) == "replica-b"
        assert not await store.renew(job_id, "replica-a", 300)
        await store.release(job_id, "replica-b")
        assert await store.holder(job_id) is None

    with_stores(redis_server.url, 1, body)


def test_a_job_is_invisible_until_written_whole(redis_server):
    """``create`` makes the job visible last: while its items are being written no other
    replica sees a job (a crash then leaves no half job to run)."""

    async def body(store: RedisJobStore, reader: RedisJobStore) -> None:
        seen: list[tuple[str, int, int]] = []
        creating = asyncio.create_task(store.create(items(20_000), None, "online"))
        while not creating.done():
            for job_id in await reader.running():
                status = await reader.status(job_id)
                assert status is not None
                seen.append((job_id, len(await reader.pending(job_id)), status.total))
        job_id = await creating
        for _ in range(3):
            status = await reader.status(job_id)
            assert status is not None
            seen.append((job_id, len(await reader.pending(job_id)), status.total))
        assert all(s == (job_id, 20_000, 20_000) for s in seen), seen[:3]

    with_stores(redis_server.url, 2, body)
