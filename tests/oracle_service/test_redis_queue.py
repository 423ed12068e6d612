"""The shared teacher queue on a real redis-server, what only it has beyond the contract both
queues keep (``tests/oracle_service/contracts/test_teacher_queue.py``): dedup and pacing across
queues (each standing for a replica) on one Redis, the shared view, a killed replica's ask."""

from __future__ import annotations

import asyncio
import contextlib

import pytest

from oracle_service.metrics import Metrics
from oracle_service.store.connection import RedisStore
from oracle_service.teacher.redis import SharedTeacherQueue
from tests.oracle_service.contracts.test_teacher_queue import GatedLink, queries

MODEL = "claude:test"
pytestmark = [pytest.mark.anyio, pytest.mark.integration]


@contextlib.asynccontextmanager
async def replicas(url: str, n: int = 1, **options):
    """``n`` shared queues on ``url``, each with its own link and its own store list."""
    made, stores = [], []
    for _ in range(n):
        link, stored = GatedLink(), []
        stores.append(RedisStore(url))  # each replica's own connection
        queue = SharedTeacherQueue(
            {"claude": link},
            Metrics(),
            lambda key, answer, source, model, stored=stored: stored.append(key),
            redis_store=stores[-1],
            **options,
        )
        made.append((queue, link, stored))
    tasks = []
    try:
        yield made, lambda: tasks.extend(asyncio.create_task(q.run()) for q, _, _ in made)
    finally:
        for task in tasks:
            task.cancel()
        await asyncio.gather(*tasks, return_exceptions=True)
        for queue, _, _ in made:
            await queue.aclose()
        for store in stores:
            await store.aclose()


async def wait_for(predicate, timeout: float = 20.0) -> None:
    loop = asyncio.get_running_loop()
    deadline = loop.time() + timeout
    while not await predicate():
        assert loop.time() < deadline, "condition not reached in time"
        await asyncio.sleep(0.02)


async def test_a_prompt_is_asked_once_across_replicas(redis_server):
    """The same four prompts offered to three queues on one Redis, while the first asks are in
    flight and after: each is asked once in all; the rest count as duplicates."""
    async with replicas(redis_server.url, 3, concurrency=2) as (made, start):
        qs = queries(4)
        for link in (link for _, link, _ in made):
            link.gate.clear()
        start()
        for queue, _, _ in made:
            for query in qs:
                queue.offer("claude", query, 0.5)
        first = made[0][0]

        async def all_taken() -> bool:
            shared = await first.refresh()
            return shared["depth"] == 0 and shared["in_flight"] == 4

        await wait_for(all_taken)  # every prompt is being asked, by one replica or another
        for queue, _, _ in made:  # offered again while in flight: duplicates
            queue.offer("claude", qs[0], 0.9)

        async def all_offers_in() -> bool:
            return (await first.refresh())["counts"].get("duplicates", 0) >= 8 + 3

        await wait_for(all_offers_in)
        for _, link, _ in made:
            link.gate.set()
        await wait_for(lambda: first.drained(0))
        await first.refresh()
        view = first.view()
    asked = [pid for _, link, _ in made for pid in link.asked]
    assert sorted(asked) == sorted(q.prompt_id for q in qs)  # once each, in all
    assert view["queued"] == 4 and view["duplicates"] == 8 + 3
    assert view["asked"] == 4 and view["answered"] == 4


async def test_the_pace_is_shared_by_every_replica(redis_server):
    """Three queues, each with free slots, three asks per (long) window between them: three
    asks start in all, whichever replicas take them, and the rest wait in Redis."""
    options = {"concurrency": 4, "calls_per_window": 3, "window_s": 600.0}
    async with replicas(redis_server.url, 3, **options) as (made, start):
        start()
        qs = queries(12)
        for i, query in enumerate(qs):
            made[i % 3][0].offer("claude", query, 0.5)
        first = made[0][0]

        async def three_answered() -> bool:
            return (await first.refresh())["counts"].get("answered", 0) == 3

        await wait_for(three_answered)
        await asyncio.sleep(1.0)  # many pops later: nothing more starts in this window
        shared = await first.refresh()
        views = [q.view() for q, _, _ in made]
        for queue, _, _ in made[1:]:
            await queue.refresh()
        others = [q.view() for q, _, _ in made[1:]]
    assert sum(len(link.asked) for _, link, _ in made) == 3
    assert shared["calls"] == 3 and shared["depth"] == 9
    assert views[0]["calls_in_window"] == 3 and views[0]["asked"] == 3
    assert all(v["depth"] == 9 and v["calls_in_window"] == 3 for v in others)  # one view


async def test_a_pace_window_that_ends_lets_the_next_asks_start(redis_server):
    options = {"concurrency": 4, "calls_per_window": 2, "window_s": 1.0}
    async with replicas(redis_server.url, 2, **options) as (made, start):
        start()
        for i, query in enumerate(queries(6)):
            made[i % 2][0].offer("claude", query, 0.5)
        for queue, _, _ in made:
            await wait_for(lambda queue=queue: queue.drained(0), timeout=30)
    starts = sorted(t for _, link, _ in made for t in link.started)
    assert len(starts) == 6
    # Two per window: the third ask starts no sooner than a window after the first. Measured
    # here, after each pop returns, so with an allowance for a busy event loop's delays; asks
    # unpaced would start within milliseconds of each other.
    assert all(starts[i + 2] - starts[i] > 1.0 - 0.3 for i in range(len(starts) - 2))


async def test_a_killed_replicas_in_flight_item_can_be_queued_again(redis_server):
    """A replica that dies mid-ask leaves its in-flight entry, which keeps the prompt from being
    queued again only until it expires (``ask_ttl_s``)."""
    async with replicas(redis_server.url, 2, ask_ttl_s=2.0, concurrency=1) as (made, _start):
        (dying, dead_link, _), (other, link, stored) = made
        dead_link.gate.clear()  # it never answers: it stands for a replica killed mid-ask
        query = queries(1)[0]
        dying_worker = asyncio.create_task(dying.run())
        dying.offer("claude", query, 0.5)
        await wait_for(lambda: _shared_in_flight(other, 1))
        while not dead_link.asked:  # the ask has reached the link
            await asyncio.sleep(0.01)
        dying_worker.cancel()  # no end of the ask reaches Redis (as with SIGKILL)
        await asyncio.gather(dying_worker, return_exceptions=True)
        other.offer("claude", query, 0.5)
        await other._send()
        assert (await other.refresh())["counts"].get("duplicates") == 1  # still in flight
        await asyncio.sleep(2.1)  # its entry expires
        worker = asyncio.create_task(other.run())
        try:
            other.offer("claude", query, 0.5)
            await wait_for(lambda: _answered(other, 1))
        finally:
            worker.cancel()
            await asyncio.gather(worker, return_exceptions=True)
    assert dead_link.asked == [query.prompt_id]
    assert link.asked == [query.prompt_id] and stored == [query.prompt_id]


async def _shared_in_flight(queue: SharedTeacherQueue, n: int) -> bool:
    return (await queue.refresh())["in_flight"] == n


async def _answered(queue: SharedTeacherQueue, n: int) -> bool:
    return (await queue.refresh())["counts"].get("answered", 0) == n
