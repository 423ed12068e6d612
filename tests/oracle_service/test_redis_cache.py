"""The answer cache and the single-flight locks in Redis, between handles of two "replicas"."""

from __future__ import annotations

import asyncio
import time
from typing import TYPE_CHECKING

import pytest

from oracle_service.cache import AnswerCache
from oracle_service.cache.redis import SharedAnswers
from oracle_service.contract.schemas import Action
from oracle_service.links.base import Answer, Pass
from oracle_service.store.connection import RedisStore, connect, key
from oracle_service.store.flight import Flights
from tests.conftest import highway_obs
from tests.helpers.jobs import results_async, wait_done_async
from tests.helpers.llm import DECIDE, claude_settings, llm_app

if TYPE_CHECKING:
    from tests.helpers.servers import RedisServer


def _cache(tmp_path, url: str, memory_entries: int = 0, **store) -> AnswerCache:
    return AnswerCache(tmp_path, memory_entries, shared=SharedAnswers(RedisStore(url, **store)))


def _calls(url: str, command: str) -> int:
    """How often Redis ran ``command`` (its own statistics)."""
    stats = connect(url).info("commandstats")
    return int(stats.get(f"cmdstat_{command}", {}).get("calls", 0))


def test_replicas_share_answers_and_a_batch_is_one_lookup(tmp_path, redis_server: RedisServer):
    async def body() -> None:
        one = _cache(tmp_path / "one", redis_server.url)
        two = _cache(tmp_path / "two", redis_server.url)
        llm = Answer(Action.SLOWER, 1.0, "close leader", source="claude", model="claude:m")
        one.set("p1", llm)
        await one.flush()
        (got,) = await two.aget_many(["p1"])  # no memory front: from Redis
        assert got == llm and two.where.startswith("redis at ")
        async with one.batched():  # written at the end of the block, in one command
            for i in range(5):
                one.set(f"b{i}", Answer(Action(i), source="heuristic", model="heuristic"))
            assert await two.aget_many(["b0"]) == [None]
        before = _calls(redis_server.url, "hmget")
        found = await two.aget_many(["b0", "p1", "nope", "b4"])
        assert _calls(redis_server.url, "hmget") == before + 1
        actions = [a.action if a else None for a in found]
        assert actions == [Action(0), Action.SLOWER, None, Action(4)]
        one.count_soon()
        await asyncio.sleep(0.1)
        assert one.entries == 6
        for cache in (one, two):
            await cache.aclose()

    asyncio.run(body())


@pytest.mark.anyio
async def test_a_shared_cache_that_does_not_answer_holds_its_lookup_not_the_event_loop(
    tmp_path,
):
    """A Redis that accepts connections and never answers (a stopped or overloaded server):
    the lookup waits out its socket timeout and misses, while the rest of the service's event
    loop goes on (the cache link reads the shared store with ``redis.asyncio``)."""
    import socket

    from oracle_service.contract.schemas import Observation
    from oracle_service.links.base import Query
    from oracle_service.links.cache import CacheLink

    hole = socket.socket()  # the kernel completes the handshakes; nothing ever reads or replies
    hole.bind(("127.0.0.1", 0))
    hole.listen(8)
    cache = _cache(tmp_path, f"redis://127.0.0.1:{hole.getsockname()[1]}/0")
    link = CacheLink(cache)
    query = Query.of(Observation.model_validate(highway_obs()), "claude:m")
    ticks = 0

    async def tick() -> None:
        nonlocal ticks
        while True:
            await asyncio.sleep(0.01)
            ticks += 1

    ticker = asyncio.create_task(tick())
    try:
        start = time.monotonic()
        assert await link.answer(query) == Pass(reason="miss")
        waited = time.monotonic() - start
    finally:
        ticker.cancel()
        hole.close()
    assert waited >= 1.0  # it did wait on the silent server (its socket timeout)
    assert ticks >= 20  # ...and the loop ran all the while (blocked, it would tick once)
    assert isinstance(cache._store, SharedAnswers)
    assert "Timeout" in str(cache._store.store.error)  # the breaker is open: it timed out


@pytest.mark.anyio
async def test_the_lookups_of_one_turn_of_the_loop_are_one_hmget(tmp_path, redis_server):
    """Twenty requests' lookups that reach the store in one turn of the event loop (as the
    requests of one read from the sockets do) are sent as one HMGET; each gets its own keys'
    records, in its order, hits and misses alike; a lookup whose request was cancelled leaves
    the batch and the others are answered; a lone lookup is one HMGET of its own."""
    writer = _cache(tmp_path / "w", redis_server.url)
    for i in range(30):
        writer.set(f"k{i}", Answer(Action(i % 5), source="heuristic", model="heuristic"))
    await writer.flush()
    store = SharedAnswers(RedisStore(redis_server.url))
    wanted = [[f"k{(7 * n + j) % 40}" for j in range(1 + n % 4)] for n in range(20)]
    before = _calls(redis_server.url, "hmget")
    lookups = [asyncio.ensure_future(store.get_many(keys)) for keys in wanted]
    gone = asyncio.ensure_future(store.get_many(["k1", "k2"]))
    await asyncio.sleep(0)  # every lookup has joined the turn's batch
    gone.cancel()
    found = await asyncio.gather(*lookups)
    assert _calls(redis_server.url, "hmget") == before + 1 and store.batches == 1
    for keys, records in zip(wanted, found, strict=True):
        expected = [int(k[1:]) % 5 if int(k[1:]) < 30 else None for k in keys]
        assert [r["action"] if r else None for r in records] == expected
    assert gone.cancelled()
    (alone,) = await store.get_many(["k3"])
    assert alone is not None and alone["action"] == 3
    assert _calls(redis_server.url, "hmget") == before + 2 and store.batches == 2
    assert await store.get_many([]) == [] and store.batches == 2  # nothing to ask
    await store.aclose()
    await store.store.aclose()
    await writer.aclose()


@pytest.mark.anyio
async def test_the_lookups_of_one_turn_all_miss_when_redis_does_not_answer(tmp_path):
    """A Redis that accepts connections and never answers: every lookup of the turn waits out
    the one HMGET's socket timeout and is a miss."""
    import socket

    hole = socket.socket()
    hole.bind(("127.0.0.1", 0))
    hole.listen(8)
    store = SharedAnswers(RedisStore(f"redis://127.0.0.1:{hole.getsockname()[1]}/0"))
    try:
        found = await asyncio.gather(*(store.get_many([f"k{i}", "x"]) for i in range(5)))
    finally:
        hole.close()
    assert found == [[None, None]] * 5 and store.batches == 1


async def _ask_counting(calls: list[str], who: str, delay: float) -> Answer | Pass:
    calls.append(who)
    await asyncio.sleep(delay)
    return Answer(Action.FASTER, 1.0, "clear", model="claude:m")


@pytest.mark.anyio
async def test_one_call_for_one_prompt_across_replicas(redis_server):
    a = Flights(RedisStore(redis_server.url, replica="a"), lock_s=5.0)
    b = Flights(RedisStore(redis_server.url, replica="b"), lock_s=5.0)
    calls: list[str] = []
    results = await asyncio.gather(
        a.run("m|p", lambda: _ask_counting(calls, "a", 0.3)),
        b.run("m|p", lambda: _ask_counting(calls, "b", 0.3)),
        b.run("m|p", lambda: _ask_counting(calls, "b", 0.3)),
    )
    assert len(calls) == 1  # the others waited for its result
    assert all(r == results[0] for r in results) and results[0].action == Action.FASTER
    assert a.joined + b.joined == 2
    # A pass is shared like an answer: what a joiner in the owner's process would get.
    passed = await asyncio.gather(
        a.run("m|q", _passing), b.run("m|q", lambda: _ask_counting(calls, "b", 0))
    )
    assert all(isinstance(r, Pass) and r.reason == "budget" for r in passed)
    assert len(calls) == 1


async def _passing() -> Pass:
    await asyncio.sleep(0.3)
    return Pass(reason="budget", failed=True, detail="spent")


@pytest.mark.anyio
async def test_a_lock_whose_owner_died_is_taken_over(redis_server):
    store = RedisStore(redis_server.url, replica="survivor")
    # A replica took the lock and was killed: nobody renews it, no result will come.
    store.text.set(key("flight", "m|p"), "dead:0", px=600)
    flights = Flights(store, lock_s=5.0)
    calls: list[str] = []
    result = await flights.run("m|p", lambda: _ask_counting(calls, "survivor", 0))
    assert calls == ["survivor"] and flights.taken_over == 1
    assert isinstance(result, Answer)
    assert store.text.get(key("flight", "m|p")) is None  # given back when done


@pytest.mark.anyio
async def test_a_lock_is_renewed_while_its_call_outlasts_it(redis_server):
    # A short lock (a dead owner's prompt waits little) and an LLM call three times as long:
    # the owner renews the lock, so the other replica waits for its result instead of asking.
    a = Flights(RedisStore(redis_server.url, replica="a"), lock_s=0.6)
    b = Flights(RedisStore(redis_server.url, replica="b"), lock_s=0.6)
    calls: list[str] = []

    async def later() -> Answer | Pass:
        await asyncio.sleep(0.1)  # a has the lock by now
        return await b.run("m|long", lambda: _ask_counting(calls, "b", 0))

    first, second = await asyncio.gather(
        a.run("m|long", lambda: _ask_counting(calls, "a", 1.8)), later()
    )
    assert calls == ["a"] and b.joined == 1 and b.taken_over == 0
    assert second == first


@pytest.mark.anyio
async def test_a_replica_started_while_redis_is_away_answers_and_catches_up(
    tmp_path, redis_server, fake_anthropic
):
    fake_anthropic.answer = DECIDE
    redis_server.stop()
    obs = highway_obs(speed=22.0)
    async with llm_app(tmp_path, store=redis_server.url, **claude_settings(fake_anthropic)) as (
        http,
        _,
    ):
        r = await http.post("/recommend", json=obs)
        assert r.status_code == 200 and r.json()["source"] == "heuristic"
        assert r.json()["fallback"] is True  # the LLM link passed: no ledger, no call
        assert fake_anthropic.calls == 0
        for method, path, body in (
            ("GET", "/budget", None),
            ("PUT", "/budget", {"limit_calls": 5}),
            ("PUT", "/backend", {"chain": ["heuristic"]}),
        ):
            r = await http.request(method, path, json=body, headers={"X-Admin-Key": "adm"})
            assert r.status_code == 503 and "unreachable" in r.json()["detail"], (path, r.text)
            assert r.headers["retry-after"] == "1"
        backend = (await http.get("/backend")).json()  # its own chain, with the store's state
        assert "unreachable" in backend["links"]["cache"]["detail"]
        redis_server.start()
        deadline = time.monotonic() + 10
        while (await http.get("/budget")).status_code != 200:
            assert time.monotonic() < deadline
            await asyncio.sleep(0.1)
        r = await http.post("/recommend", json=obs)
        assert r.json()["source"] == "claude" and fake_anthropic.calls == 1
        budget = (await http.get("/budget")).json()
        assert budget["calls"] == 1 and budget["reserved_calls"] == 0


@pytest.mark.anyio
async def test_a_label_workers_answers_reach_the_shared_cache(tmp_path, redis_server):
    items = [
        highway_obs(speed=18.0, others=[[1.0, 12.0 + 7.0 * i, 0.0, -1.0, 0.0]]) for i in range(30)
    ]
    chain = {"chain": "cache,heuristic", "store": redis_server.url}
    async with llm_app(tmp_path / "a", **chain) as (http, app):
        job = (await http.post("/label", json={"items": items})).json()
        await wait_done_async(http, job["job_id"])
        labeled = await results_async(http, job["job_id"])
        assert app.state.jobs.worker._pool is not None  # answered in the worker process
    assert connect(redis_server.url).hlen(key("answers")) == 30
    async with llm_app(tmp_path / "b", **chain) as (http, _):  # another replica, its own files
        asked = [(await http.post("/recommend", json=item)).json() for item in items]
    assert {a["source"] for a in asked} == {"cache"}
    assert [a["action"] for a in asked] == [r["action"] for r in labeled]
