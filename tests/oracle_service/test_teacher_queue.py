"""The teacher queue on its own: priority by uncertainty, eviction when full, pacing, the store."""

from __future__ import annotations

import asyncio
import time

import pytest

from oracle_service.backends.base import Answer, Link, Pass, Query
from oracle_service.metrics import Metrics
from oracle_service.schemas import Action, LinkStatus, Observation
from oracle_service.teacher_queue import TeacherQueue
from tests.conftest import distinct_observations

pytestmark = pytest.mark.anyio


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
        return "claude:test"

    def status(self) -> LinkStatus:
        return LinkStatus(available=True, detail="test")

    async def answer(self, query: Query) -> Answer | Pass:
        self.asked.append(query.prompt_id)
        self.started.append(time.monotonic())
        await self.gate.wait()
        if query.observation.last_action == "SLOWER":
            return Pass(reason="budget", failed=True)
        return Answer(action=Action.SLOWER, model=self.model)


def queries(n: int) -> list[Query]:
    bodies = distinct_observations(n)
    return [Query.of(Observation.model_validate(b), "claude:test") for b in bodies]


async def settle() -> None:
    for _ in range(5):
        await asyncio.sleep(0)


async def test_the_most_uncertain_is_asked_first_and_the_least_is_evicted():
    link = GatedLink()
    stored: list[str] = []
    queue = TeacherQueue(
        {"claude": link}, Metrics(), lambda key, *_: stored.append(key), capacity=2, concurrency=1
    )
    worker = asyncio.create_task(queue.run())
    a, b, c, d, e = queries(5)
    link.gate.clear()
    assert queue.offer("claude", a, 0.1) == "queued"
    await settle()
    assert link.asked == [a.prompt_id]  # asked at once, now waiting on the gate
    assert queue.offer("claude", b, 0.3) == "queued"
    assert queue.offer("claude", c, 0.6) == "queued"
    assert queue.offer("claude", a, 0.9) == "duplicate"  # being asked
    assert queue.offer("claude", c, 0.9) == "duplicate"  # waiting
    assert queue.offer("claude", d, 0.5) == "queued"  # full: evicts b, the least uncertain
    assert queue.offer("claude", e, 0.2) == "dropped"  # full of more uncertain ones
    assert queue.depth == 2
    link.gate.set()
    assert await queue.drained(timeout=5)
    worker.cancel()
    await asyncio.gather(worker, return_exceptions=True)
    assert link.asked == [a.prompt_id, c.prompt_id, d.prompt_id]
    assert stored == link.asked  # every answer written under its prompt id
    counts = queue.counts
    assert (counts.queued, counts.duplicates, counts.evicted, counts.dropped) == (4, 2, 1, 1)
    assert (counts.asked, counts.answered) == (3, 3)


async def test_equal_uncertainty_goes_oldest_first():
    link = GatedLink()
    queue = TeacherQueue({"claude": link}, Metrics(), None, concurrency=1)
    items = queries(6)
    link.gate.clear()
    for q in items:
        queue.offer("claude", q, 0.0)
    worker = asyncio.create_task(queue.run())
    await settle()
    link.gate.set()
    assert await queue.drained(timeout=5)
    worker.cancel()
    await asyncio.gather(worker, return_exceptions=True)
    assert link.asked == [q.prompt_id for q in items]


async def test_no_more_asks_start_in_a_window_than_the_pace():
    link = GatedLink()
    queue = TeacherQueue(
        {"claude": link}, Metrics(), None, concurrency=4, calls_per_window=2, window_s=0.4
    )
    worker = asyncio.create_task(queue.run())
    for q in queries(6):
        queue.offer("claude", q, 0.0)
    assert await queue.drained(timeout=10)
    worker.cancel()
    await asyncio.gather(worker, return_exceptions=True)
    starts = link.started
    assert len(starts) == 6
    # Any three consecutive starts span at least one window.
    assert all(starts[i + 2] - starts[i] >= 0.4 - 0.01 for i in range(len(starts) - 2))


async def test_a_pass_is_counted_by_reason_and_nothing_is_stored():
    link = GatedLink()
    stored: list[str] = []
    queue = TeacherQueue({"claude": link}, Metrics(), lambda key, *_: stored.append(key))
    worker = asyncio.create_task(queue.run())
    body = distinct_observations(1)[0] | {"last_action": "SLOWER"}
    query = Query.of(Observation.model_validate(body), "claude:test")
    queue.offer("claude", query, 0.5)
    assert await queue.drained(timeout=5)
    worker.cancel()
    await asyncio.gather(worker, return_exceptions=True)
    assert queue.counts.failed == {"budget": 1} and stored == []
    assert queue.view()["failed"] == {"budget": 1}
