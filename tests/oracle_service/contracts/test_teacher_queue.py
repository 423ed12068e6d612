"""The contract of :class:`oracle_service.teacher.TeacherQueue`, run on both queues: in memory
(``LocalTeacherQueue``) and in a real redis-server (``SharedTeacherQueue``).

Offers' outcomes (the same documented values from both), the order (most uncertain first, then
oldest; the least uncertain evicted), dedup, pacing, passes counted by reason, bad options
refused, many concurrent offers of few prompts (each queued and asked once), a restart (the
shared queue's waiting items survive its replica and redis-server; the embedded queue's are lost
with its process, as documented), and Redis away (the shared queue's offers dropped, its worker
going on once Redis is back).
"""

from __future__ import annotations

import asyncio
import contextlib
import time
from collections.abc import AsyncIterator, Awaitable, Callable
from typing import Any

import pytest

from oracle_service.contract.schemas import Action, LinkStatus, Observation
from oracle_service.links.base import Answer, Link, Pass, Query
from oracle_service.metrics import Metrics
from oracle_service.store.connection import RedisStore
from oracle_service.teacher import LocalTeacherQueue, TeacherQueue
from oracle_service.teacher.redis import SharedTeacherQueue
from tests.conftest import distinct_observations
from tests.helpers.stores import both_implementations

MODEL = "claude:test"


class GatedLink(Link):
    """An LLM-like link that records what it is asked, in order, and waits for a gate."""

    name = "claude"
    teacher = True
    waits_on_io = True

    def __init__(self) -> None:
        self.asked: list[str] = []
        self.started: list[float] = []
        self.gate = asyncio.Event()
        self.gate.set()

    @property
    def model(self) -> str:
        return MODEL

    def status(self) -> LinkStatus:
        return LinkStatus(available=True, detail="test")

    async def answer(self, query: Query) -> Answer | Pass:
        self.asked.append(query.prompt_id)
        self.started.append(time.monotonic())
        await self.gate.wait()
        if query.observation.last_action == "SLOWER":
            return Pass(reason="budget", failed=True)
        return Answer(action=Action.SLOWER, model=self.model)


def queries(n: int, **extra: Any) -> list[Query]:
    bodies = distinct_observations(n)
    return [Query.of(Observation.model_validate(b | extra), MODEL) for b in bodies]


async def wait_for(predicate: Callable[[], Awaitable[bool]], timeout: float = 20.0) -> None:
    loop = asyncio.get_running_loop()
    deadline = loop.time() + timeout
    while not await predicate():
        assert loop.time() < deadline, "condition not reached in time"
        await asyncio.sleep(0.01)


class Queues:
    """Makes queues of one kind; for Redis every queue is another replica's on one server."""

    def __init__(self, kind: str, server: Any = None) -> None:
        self.kind = kind
        self.server = server

    @contextlib.asynccontextmanager
    async def open(
        self, **options: Any
    ) -> AsyncIterator[tuple[TeacherQueue, GatedLink, list[str]]]:
        link, stored = GatedLink(), []

        def store(key: str, answer: Answer, source: str, model: str) -> None:
            stored.append(key)

        queue: TeacherQueue
        redis: RedisStore | None = None
        if self.kind == "memory":
            queue = LocalTeacherQueue({"claude": link}, Metrics(), store, **options)
        else:
            redis = RedisStore(self.server.url)
            queue = SharedTeacherQueue(
                {"claude": link}, Metrics(), store, redis_store=redis, **options
            )
        try:
            yield queue, link, stored
        finally:
            await queue.aclose()
            if redis is not None:
                await redis.aclose()

    def run(self, body: Callable[[Queues], Awaitable[None]]) -> None:
        asyncio.run(body(self))


queues = both_implementations("memory", lambda kind, tmp, server: Queues(kind, server))


@contextlib.asynccontextmanager
async def working(queue: TeacherQueue) -> AsyncIterator[None]:
    worker = asyncio.create_task(queue.run())
    try:
        yield
    finally:
        worker.cancel()
        await asyncio.gather(worker, return_exceptions=True)


async def view(queue: TeacherQueue) -> dict[str, Any]:
    if isinstance(queue, SharedTeacherQueue):
        await queue.refresh()
    return dict(queue.view())


def test_offers_say_what_became_of_them_and_the_most_uncertain_goes_first(
    queues: Queues,
) -> None:
    async def body(queues: Queues) -> None:
        async with queues.open(capacity=2, concurrency=1) as (queue, link, stored):
            a, b, c, d, e = queries(5)
            link.gate.clear()
            async with working(queue):
                assert await queue.offer("claude", a, 0.1) == "queued"

                async def a_asked() -> bool:
                    return link.asked == [a.prompt_id]

                await wait_for(a_asked)  # asked at once, now waiting on the gate
                assert await queue.offer("claude", b, 0.3) == "queued"
                assert await queue.offer("claude", c, 0.6) == "queued"
                assert await queue.offer("claude", a, 0.9) == "duplicate"  # being asked
                assert await queue.offer("claude", c, 0.9) == "duplicate"  # waiting
                assert await queue.offer("claude", d, 0.5) == "queued"  # evicts b
                assert await queue.offer("claude", e, 0.2) == "dropped"  # full of surer ones
                assert (await view(queue))["depth"] == 2
                link.gate.set()
                assert await queue.drained(timeout=10)
                seen = await view(queue)
        assert link.asked == [a.prompt_id, c.prompt_id, d.prompt_id]
        assert stored == link.asked  # every answer written under its prompt id
        counts = tuple(seen[n] for n in ("queued", "duplicates", "evicted", "dropped"))
        assert counts == (4, 2, 1, 1)
        assert (seen["asked"], seen["answered"], seen["depth"], seen["in_flight"]) == (3, 3, 0, 0)

    queues.run(body)


def test_equal_uncertainty_goes_oldest_first_and_passes_count_by_reason(queues: Queues) -> None:
    async def body(queues: Queues) -> None:
        async with queues.open(concurrency=1) as (queue, link, stored):
            items = queries(4)
            (refused,) = queries(1, last_action="SLOWER")  # the link passes ("budget")
            outcomes = [queue.offer("claude", q, 0.0) for q in [*items, refused]]
            async with working(queue):
                assert await asyncio.gather(*outcomes) == ["queued"] * 5
                assert await queue.drained(timeout=10)
                seen = await view(queue)
        assert link.asked == [q.prompt_id for q in items] + [refused.prompt_id]
        assert stored == [q.prompt_id for q in items]
        assert seen["answered"] == 4 and seen["failed"] == {"budget": 1} and seen["asked"] == 5

    queues.run(body)


def test_no_more_asks_start_in_a_window_than_the_pace(queues: Queues) -> None:
    async def body(queues: Queues) -> None:
        options = {"concurrency": 4, "calls_per_window": 2, "window_s": 0.6}
        async with queues.open(**options) as (queue, link, _):
            async with working(queue):
                await asyncio.gather(*(queue.offer("claude", q, 0.0) for q in queries(6)))
                assert await queue.drained(timeout=20)
        starts = link.started
        assert len(starts) == 6
        # Any three consecutive starts span a window (less a busy loop's allowance; unpaced
        # they would start within milliseconds of each other).
        assert all(starts[i + 2] - starts[i] > 0.6 - 0.2 for i in range(len(starts) - 2))

    queues.run(body)


def test_many_offers_of_few_prompts_at_once_queue_and_ask_each_once(queues: Queues) -> None:
    async def body(queues: Queues) -> None:
        async with queues.open(concurrency=3) as (queue, link, stored):
            prompts = queries(10)
            link.gate.clear()
            async with working(queue):
                outcomes = await asyncio.gather(
                    *(queue.offer("claude", prompts[i % 10], 0.5) for i in range(50))
                )
                assert outcomes.count("queued") == 10 and outcomes.count("duplicate") == 40
                link.gate.set()
                assert await queue.drained(timeout=20)
                seen = await view(queue)
        assert sorted(link.asked) == sorted(q.prompt_id for q in prompts)  # once each
        assert sorted(stored) == sorted(link.asked)
        assert (seen["queued"], seen["duplicates"], seen["answered"]) == (10, 40, 10)

    queues.run(body)


@pytest.mark.parametrize(
    ("option", "value", "named"),
    [
        ("capacity", 0, "room for at least 1 item"),
        ("concurrency", 0, "concurrency must be at least 1"),
        ("calls_per_window", 0, "calls_per_window must be at least 1"),
        ("window_s", 0.0, "window_s must be positive"),
    ],
)
def test_bad_options_are_refused_naming_them(
    queues: Queues, option: str, value: float, named: str
) -> None:
    async def body(queues: Queues) -> None:
        with pytest.raises(ValueError, match=named):
            async with queues.open(**{option: value}):
                pass

    queues.run(body)


def test_what_waits_at_a_restart(queues: Queues) -> None:
    """The shared queue's waiting items survive their replica and a restart of redis-server
    (its append-only file), and another replica asks them; the embedded queue's go with its
    process (documented: at most the queue is lost)."""

    async def body(queues: Queues) -> None:
        items = queries(3)
        async with queues.open() as (queue, _, _):
            outcomes = [queue.offer("claude", q, 0.5) for q in items]
            if isinstance(queue, SharedTeacherQueue):
                await queue._send()  # in Redis (the worker's sender, without asking)
            assert await asyncio.gather(*outcomes) == ["queued"] * 3
        if queues.server is not None:
            queues.server.restart()
        async with queues.open() as (again, link, stored):
            async with working(again):
                assert await again.drained(timeout=20)
        survives = queues.kind == "redis"
        assert sorted(link.asked) == (sorted(q.prompt_id for q in items) if survives else [])
        assert sorted(stored) == sorted(link.asked)

    queues.run(body)


@pytest.mark.slow  # a redis-server
def test_redis_away_drops_offers_and_the_queue_goes_on_once_it_is_back(redis_server: Any) -> None:
    """What the shared queue does where the embedded one has no counterpart: an offer that
    cannot reach Redis is ``dropped`` (the chain offers its prompt again later), never an error
    on the request's path, and the worker outlives the outage and asks what is offered after."""

    async def body() -> None:
        link, stored = GatedLink(), []

        def store(key: str, answer: Answer, source: str, model: str) -> None:
            stored.append(key)

        redis = RedisStore(redis_server.url, retry_interval=0.1)
        queue = SharedTeacherQueue({"claude": link}, Metrics(), store, redis_store=redis)
        before, after = queries(2)
        try:
            async with working(queue):
                redis_server.kill()
                assert await asyncio.wait_for(queue.offer("claude", before, 0.5), 20) == "dropped"
                redis_server.start()
                deadline = time.monotonic() + 20
                while (outcome := await queue.offer("claude", after, 0.5)) == "dropped":
                    assert time.monotonic() < deadline, "offers still dropped with Redis back"
                    await asyncio.sleep(0.1)
                assert outcome == "queued"
                assert await queue.drained(timeout=20)
        finally:
            await queue.aclose()
            await redis.aclose()
        assert link.asked == [after.prompt_id] and stored == link.asked

    asyncio.run(body())
