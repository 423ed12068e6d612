"""The leased job runner in-process (its real lifespan on the test's event loop) on a real
redis-server: a replica that loses its lease stops, a free lease is taken up again, and a
Message Batch job taken over by another replica polls the same batch."""

from __future__ import annotations

import asyncio
import time

import pytest

from fakes import FakeAnthropic
from oracle_service.jobs.leases import LeasedJobs
from tests.conftest import distinct_observations
from tests.helpers.jobs import results_async, wait_done_async
from tests.helpers.llm import DECIDE, claude_settings, llm_app
from tests.oracle_service.test_label import batch_cost

pytestmark = [pytest.mark.anyio, pytest.mark.integration]


async def until(predicate, timeout: float = 30.0) -> None:
    """Wait for ``predicate()`` (a value, or an awaitable of one) to be true."""

    async def holds() -> bool:
        value = predicate()
        return bool(await value if asyncio.iscoroutine(value) else value)

    deadline = time.monotonic() + timeout
    while not await holds():
        assert time.monotonic() < deadline, "condition not reached in time"
        await asyncio.sleep(0.02)


async def test_a_replica_that_loses_its_lease_stops_and_a_free_lease_is_taken_up(
    tmp_path, redis_server
):
    lease_s = 0.6
    with FakeAnthropic(answer=DECIDE, latency=0.05) as fake:
        settings = claude_settings(
            fake, store=redis_server.url, job_lease_s=lease_s, label_concurrency=2
        )
        async with llm_app(tmp_path, **settings) as (http, app):
            runner = app.state.jobs
            assert isinstance(runner.schedule, LeasedJobs)
            store = runner.store

            async def done() -> int:
                return (await store.status(job_id)).done

            items = distinct_observations(40)
            job_id = (await http.post("/label", json={"items": items, "backend": "claude"})).json()[
                "job_id"
            ]
            await until(lambda: _at_least(done(), 4))
            holder = await store.holder(job_id)
            assert holder == runner.schedule.replica == app.state.shared.store.replica
            # Another replica takes the lease (this one's expired, say, during a long pause).
            lease = store._key(job_id, "lease")
            await store.redis_store.aio.set(lease, "thief", px=60_000)
            await until(lambda: job_id not in runner._tasks)  # noticed at its next renewal
            stopped_at = await done()
            await asyncio.sleep(3 * lease_s)  # it does not work on the job any more
            asks = fake.calls
            assert await done() == stopped_at < 40 and await store.holder(job_id) == "thief"
            await asyncio.sleep(3 * lease_s)
            assert fake.calls == asks
            # The thief dies: its lease goes, and this replica's next look takes the job up.
            await store.redis_store.aio.delete(lease)
            status = await wait_done_async(http, job_id)
            labeled = await results_async(http, job_id)
    assert (status["state"], status["done"], status["failed"]) == ("done", 40, 0)
    assert [r["index"] for r in labeled] == list(range(40))
    # Asked again: at most the asks in flight at the stop (cancelled there, maybe answered).
    assert 40 <= fake.ok_calls <= 40 + 2


async def test_a_batch_job_taken_over_polls_the_same_batch(tmp_path, redis_server):
    with FakeAnthropic(answer=DECIDE, batch_pending_polls=10**6) as fake:
        settings = claude_settings(
            fake, store=redis_server.url, job_lease_s=1.0, batch_poll_seconds=0.02
        )
        items = distinct_observations(6)
        async with llm_app(tmp_path, **settings) as (http, app):
            body = {"items": items, "backend": "claude", "mode": "batch"}
            job_id = (await http.post("/label", json=body)).json()["job_id"]
            store = app.state.jobs.store
            await until(lambda: _batch_id(store, job_id))
        # That replica stopped (its lease given back) with the batch in progress; another
        # replica, with a cache directory of its own, takes the job over from Redis.
        fake.batch_pending_polls = 0
        other = {**settings, "cache_dir": tmp_path / "other-cache"}
        async with llm_app(tmp_path, **other) as (http, _app):
            status = await wait_done_async(http, job_id)
            labeled = await results_async(http, job_id)
            budget = (await http.get("/budget")).json()
    assert (status["state"], status["done"], status["mode"]) == ("done", 6, "batch")
    assert [r["index"] for r in labeled] == list(range(6))
    assert fake.batches_created == 1 and fake.batch_requests == 6
    assert budget["spent_usd"] == pytest.approx(batch_cost(fake), abs=1e-12)


async def test_an_unreachable_redis_is_a_503_on_the_label_routes(tmp_path):
    from tests.conftest import free_port

    dead = f"redis://127.0.0.1:{free_port()}/0"  # nothing listens there
    async with llm_app(tmp_path, chain="cache,heuristic", store=dead) as (http, _app):
        body = {"items": distinct_observations(2), "backend": "heuristic"}
        responses = [
            await http.post("/label", json=body),
            await http.get("/label/abc"),
            await http.get("/label/abc/results"),
            await http.post("/label/abc/resume"),
        ]
        health = await http.get("/health")
    for response in responses:
        assert response.status_code == 503, response.text
        assert "Redis" in response.json()["detail"] or "store" in response.json()["detail"]
        assert response.headers["retry-after"] == "1"
    assert health.status_code == 200


async def test_a_job_that_ended_since_it_was_listed_stays_ended(tmp_path, redis_server):
    """A replica that lists a job as running just before its holder ends it takes the lease
    after the end is written: it finds the job ended and leaves it (a failed job is resumed
    only on request, never by a look for work)."""
    async with llm_app(tmp_path, chain="cache,heuristic", store=redis_server.url) as (http, app):
        runner = app.state.jobs
        store = runner.store
        items = [o.model_dump_json() for o in map(_observation, distinct_observations(5))]
        job_id = await store.create(items, "heuristic", "online")
        await store.finish(job_id, "failed", "StorageFull: no room")  # ended by its holder
        runner.start(job_id)  # as a look that listed it before the end
        await until(lambda: job_id not in runner._tasks)
        status = (await http.get(f"/label/{job_id}")).json()
        assert len(await store.pending(job_id)) == 5 and await store.holder(job_id) is None
    assert (status["state"], status["done"], status["error"]) == (
        "failed",
        0,
        "StorageFull: no room",
    )


async def _at_least(value, n: int) -> bool:
    return await value >= n


async def _batch_id(store, job_id: str) -> bool:
    job = await store.job(job_id)
    return job is not None and job["batch_id"] is not None


def _observation(body: dict):
    from oracle_service.contract.schemas import Observation

    return Observation.model_validate(body)


class _SwallowsCancel:
    """A job store whose listing turns its task's cancellation into a Redis error, as redis-py's
    asyncio client does now and then at shutdown (the CI run of 728d8d2 hung 300 s in aclose)."""

    redis_store = None

    def __init__(self) -> None:
        self.listed = 0

    async def running(self) -> list[str]:
        import redis

        self.listed += 1
        try:
            await asyncio.sleep(60)
        except asyncio.CancelledError:
            raise redis.ConnectionError("Connection closed by server.") from None
        return []


async def test_aclose_stops_the_scan_even_when_the_client_swallows_the_cancel():
    store = _SwallowsCancel()
    jobs = LeasedJobs(store, lease_s=0.3, replica="r1")  # type: ignore[arg-type]

    class Starter:
        def start(self, job_id: str, delay: float = 0.0) -> None:
            raise AssertionError("nothing is running")

        def runs(self, job_id: str) -> bool:
            return False

    await jobs.resume(Starter(), 0.0)
    await until(lambda: store.listed == 1, timeout=5.0)
    scanner = jobs._scanner
    assert scanner is not None
    closing = asyncio.ensure_future(jobs.aclose())
    await asyncio.wait([closing], timeout=5.0)
    assert scanner.done() and closing.done(), "the scan went on after aclose"
    assert store.listed == 1
