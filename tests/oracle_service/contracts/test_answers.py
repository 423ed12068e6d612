"""The contract of :class:`oracle_service.cache.AnswerStore`, run on both stores: the diskcache
of the cache directory (``DiskAnswers``) and a real redis-server (``SharedAnswers``).

Return values (in order, None for what is not stored), malformed entries ignored, writes of many
handles at once all kept, and a restart: the process (a new handle) and, for Redis, the server
itself (its append-only file replayed).
"""

from __future__ import annotations

import asyncio
import json
import time
from collections.abc import Awaitable, Callable
from pathlib import Path
from typing import Any

import pytest

from oracle_service.cache import AnswerRecord, AnswerStore, DiskAnswers
from oracle_service.cache.redis import SharedAnswers
from oracle_service.errors import StoreUnavailable
from oracle_service.store.connection import RedisStore, connect, key
from tests.helpers.stores import both_implementations


def record(action: int = 1, source: str = "claude", rationale: str | None = "why") -> AnswerRecord:
    return AnswerRecord(
        action=action,
        confidence=1.0,
        rationale=rationale,
        source=source,
        model=f"{source}:m",
        created=1.5,
    )


class Stores:
    """Opens answer stores of one kind on one place; a second :meth:`open` is another
    process's (or replica's) handle on the same answers."""

    def __init__(self, kind: str, directory: Path, server: Any = None) -> None:
        self.kind = kind
        self.directory = directory
        self.server = server
        self.opened: list[AnswerStore] = []

    async def open(self, **options: Any) -> AnswerStore:
        store: AnswerStore
        if self.kind == "diskcache":
            store = DiskAnswers(self.directory)
        else:
            store = SharedAnswers(RedisStore(self.server.url, **options))
        self.opened.append(store)
        return store

    def corrupt(self, name: str) -> None:
        """Write a malformed entry under ``name`` behind the stores' backs."""
        if self.kind == "diskcache":
            import diskcache

            with diskcache.Cache(str(self.directory)) as disk:
                disk.set(name, {"action": "left-ish"})
        else:
            connect(self.server.url).hset(key("answers"), name, "{not json")

    async def close(self) -> None:
        for store in self.opened:
            await store.aclose()
            if isinstance(store, SharedAnswers):
                await store.store.aclose()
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
    "diskcache", lambda kind, tmp, server: Stores(kind, tmp / "cache", server)
)


def test_what_is_put_is_got_in_order_and_counted(stores: Stores) -> None:
    async def body(stores: Stores) -> None:
        one, two = await stores.open(), await stores.open()
        assert await one.get_many(["a", "b"]) == [None, None]
        assert await one.count() == 0
        assert await one.put_many({"a": record(1), "b": record(3, "heuristic", None)}) is None
        got = await two.get_many(["b", "missing", "a"])  # another handle: from the store
        assert got == [record(3, "heuristic", None), None, record(1)]
        assert await two.count() == 2
        await one.put_many({})  # nothing to write: nothing written
        assert await two.count() == 2
        assert stores.kind in one.where or "redis at" in one.where

    stores.run(body)


def test_a_malformed_entry_is_a_miss(stores: Stores) -> None:
    async def body(stores: Stores) -> None:
        store = await stores.open()
        await store.put_many({"good": record(2)})
        stores.corrupt("bad")
        assert await store.get_many(["bad", "good"]) == [None, record(2)]

    stores.run(body)


def test_many_handles_writing_at_once_lose_nothing(stores: Stores) -> None:
    async def body(stores: Stores) -> None:
        handles = [await stores.open() for _ in range(3)]
        await asyncio.gather(
            *(
                handles[i % 3].put_many({f"k{i}-{j}": record(j % 5) for j in range(20)})
                for i in range(30)
            )
        )
        wanted = [f"k{i}-{j}" for i in range(30) for j in range(20)]
        got = await handles[0].get_many(wanted)
        assert got == [record(j % 5) for _ in range(30) for j in range(20)]
        assert await handles[1].count() == 600

    stores.run(body)


def test_the_answers_survive_a_restart(stores: Stores) -> None:
    async def body(stores: Stores) -> None:
        store = await stores.open()
        await store.put_many({f"p{i}": record(i % 5) for i in range(50)})
        await stores.restart()
        again = await stores.open()
        assert await again.count() == 50
        assert await again.get_many(["p7", "p49"]) == [record(2), record(4)]

    stores.run(body)


@pytest.mark.slow  # a redis-server
def test_redis_away_misses_keeps_what_cost_money_and_refuses_to_count(
    tmp_path: Path, redis_server: Any
) -> None:
    """What the shared store does where the embedded one has no counterpart (its disk is
    there or the cache is off): misses at once, the LLM's answers written once Redis is back,
    the heuristic's let go (and counted)."""

    async def body() -> None:
        store = SharedAnswers(RedisStore(redis_server.url, retry_interval=0.1))
        redis_server.kill()
        start = time.monotonic()
        assert await store.get_many(["p", "q"]) == [None, None]
        assert time.monotonic() - start < 5  # refused at once on loopback: no backoff
        await store.put_many({"paid": record(1, "claude"), "free": record(1, "heuristic")})
        assert store.lost == 1 and len(store.backlog) == 1
        with pytest.raises(StoreUnavailable):
            await store.count()
        redis_server.start()
        deadline = time.monotonic() + 10
        while len(store.backlog) and time.monotonic() < deadline:
            await asyncio.sleep(0.05)
        assert await store.get_many(["paid", "free"]) == [record(1, "claude"), None]
        raw = connect(redis_server.url).hget(key("answers"), "paid")
        assert raw is not None and json.loads(raw)["source"] == "claude"
        await store.aclose()
        await store.store.aclose()

    asyncio.run(body())
