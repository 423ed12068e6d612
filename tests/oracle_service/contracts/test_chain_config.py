"""The contract of :class:`oracle_service.chain_config.ChainConfigStore`, run on both: this
process's chain in memory (``LocalChainConfig``) and a real redis-server (``SharedChain``).

A change is installed where it is published and (shared) reaches every other process at its
next look; many changes at once leave every process on the same one; a restart takes the
stored configuration up (shared; unless the environment changed) or the environment's
(embedded, documented); and a store that is away refuses a change before any of it is made.
"""

from __future__ import annotations

import asyncio
from collections.abc import Awaitable, Callable
from pathlib import Path
from typing import Any

import pytest

from oracle_service.cache import AnswerCache
from oracle_service.chain_config import ChainConfigStore, LocalChainConfig
from oracle_service.chain_config.redis import SharedChain
from oracle_service.domain.chain import AnswerChain, ChainConfig
from oracle_service.errors import StoreUnavailable
from oracle_service.http.composition import build_links
from oracle_service.metrics import Metrics
from oracle_service.settings import Settings
from oracle_service.store.connection import RedisStore
from tests.helpers.stores import both_implementations

ENV = ChainConfig(("cache", "heuristic"))  # what every process's environment says


class Processes:
    """Opens chains with their configuration stores of one kind; each is another process's
    (for Redis, another replica's on one server)."""

    def __init__(self, kind: str, tmp: Path, server: Any = None) -> None:
        self.kind, self.tmp, self.server = kind, tmp, server
        self.opened: list[tuple[ChainConfigStore, AnswerChain, RedisStore | None]] = []

    async def open(self, env: ChainConfig = ENV) -> tuple[ChainConfigStore, AnswerChain]:
        directory = self.tmp / f"cache-{len(self.opened)}"
        cache = AnswerCache(directory, memory_entries=0)
        chain = AnswerChain(build_links(Settings(cache_dir=directory), cache), env, Metrics())
        redis = None
        stored: ChainConfigStore
        if self.kind == "memory":
            stored = LocalChainConfig(chain)
        else:
            redis = RedisStore(self.server.url, retry_interval=0.1)
            stored = SharedChain(redis, chain)
        await stored.start()
        self.opened.append((stored, chain, redis))
        return stored, chain

    async def close(self) -> None:
        for stored, chain, redis in self.opened:
            await stored.aclose()
            await chain.aclose()
            if redis is not None:
                await redis.aclose()
        self.opened.clear()

    def run(self, body: Callable[[Processes], Awaitable[None]]) -> None:
        async def main() -> None:
            try:
                await body(self)
            finally:
                await self.close()

        asyncio.run(main())


processes = both_implementations("memory", Processes)


def test_a_change_is_installed_here_and_reaches_the_others_as_documented(
    processes: Processes,
) -> None:
    async def body(processes: Processes) -> None:
        (one, here), (two, there) = await processes.open(), await processes.open()
        change = ChainConfig(("heuristic",), 0.7, "async")
        await one.check_writable()
        assert await one.publish(change, None) is None
        assert here.config == change  # installed at once where it was made
        await two.refresh()
        shared = processes.kind == "redis"
        assert there.config == (change if shared else ENV)  # memory: another process's own
        await one.refresh()  # nothing newer: stays
        assert here.config == change

    processes.run(body)


def test_many_changes_at_once_leave_every_process_on_the_same_one(processes: Processes) -> None:
    async def body(processes: Processes) -> None:
        opened = [await processes.open() for _ in range(3)]
        changes = [ChainConfig(("heuristic",), round(0.5 + i / 100, 2)) for i in range(12)]
        await asyncio.gather(
            *(opened[i % 3][0].publish(change, None) for i, change in enumerate(changes))
        )
        for stored, _ in opened:
            await stored.refresh()
        configs = {chain.config for _, chain in opened}
        if processes.kind == "redis":
            assert len(configs) == 1 and configs.pop() in changes  # one, the last stored
            versions = {stored.version for stored, _ in opened if isinstance(stored, SharedChain)}
            assert versions == {1 + len(changes)}  # the environment's, then each change once
        else:
            assert configs <= set(changes)  # each process its own last change

    processes.run(body)


def test_a_restart_takes_up_the_stored_configuration_or_the_environments(
    processes: Processes,
) -> None:
    async def body(processes: Processes) -> None:
        stored, _ = await processes.open()
        change = ChainConfig(("heuristic",), 0.6)
        await stored.publish(change, None)
        await processes.close()  # every process ends
        if processes.server is not None:
            processes.server.restart()  # the append-only file replayed
        _, again = await processes.open()
        shared = processes.kind == "redis"
        assert again.config == (change if shared else ENV)
        other_env = ChainConfig(("cache", "surrogate", "heuristic"), 0.8)
        _, changed = await processes.open(env=other_env)  # the environment changed: it wins
        assert changed.config == other_env
        await processes.opened[0][0].refresh()
        assert again.config == (other_env if shared else ENV)

    processes.run(body)


@pytest.mark.slow  # a redis-server
def test_a_store_away_refuses_a_change_before_any_of_it_is_made(
    tmp_path: Path, redis_server: Any
) -> None:
    async def body() -> None:
        processes = Processes("redis", tmp_path, redis_server)
        try:
            stored, chain = await processes.open()
            redis_server.kill()
            with pytest.raises(StoreUnavailable, match="changing the chain"):
                await stored.check_writable()
            with pytest.raises(StoreUnavailable):
                await stored.publish(ChainConfig(("heuristic",)), None)
            await stored.refresh()  # never raises: the replica serves what it has
            assert chain.config == ENV
        finally:
            await processes.close()

    asyncio.run(body())
