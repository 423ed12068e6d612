"""The answer chain's configuration in the shared store: one ``PUT /backend`` reaches all replicas.

:class:`SharedChain` satisfies :class:`~oracle_service.chain_config.protocol.ChainConfigStore`;
every command is awaited on the store's asyncio client. The store holds one hash, ``chain``:
``config`` (the chain, the surrogate's threshold, the mode and the surrogate model file, as JSON),
``version`` (raised by every change) and ``env`` (the configuration of the environment last
applied). ``PUT /backend`` checks the change on the replica that takes it (a refused model file is a
422 there, and nothing is stored), writes it and raises the version; every replica looks at the
version every :data:`POLL_S` seconds (a version, not pub/sub: a message published while a replica or
Redis was restarting would be missed, a version is seen at the next look) and installs a newer
configuration with the same single reference swap as a local ``PUT``, loading the model file first
when it names another. ``GET /backend`` looks at the version before it answers, so any replica shows
the current chain.

At start a replica adopts the stored configuration, unless its environment's (``ORACLE_CHAIN``,
``ORACLE_SURROGATE_*``, ``ORACLE_CHAIN_MODE``) changed since the last start that applied one:
then the environment wins and reaches the others (the rule of the budget's limits).
"""

from __future__ import annotations

import asyncio
import json
import logging
from pathlib import Path
from typing import Any

from oracle_service.domain.chain import AnswerChain, ChainConfig
from oracle_service.errors import ConfigError, ModelRefused, StoreUnavailable
from oracle_service.links.surrogate import SurrogateLink
from oracle_service.store.connection import RedisStore, key

log = logging.getLogger(__name__)

POLL_S = 0.2  # [s] between two looks at the stored version

# KEYS: chain. ARGV: the environment's config. Returns {version, config}.
_ADOPT = """
local b = redis.call('HMGET', KEYS[1], 'version', 'config', 'env')
if b[2] and b[3] == ARGV[1] then return {tonumber(b[1]), b[2]} end
redis.call('HSET', KEYS[1], 'config', ARGV[1], 'env', ARGV[1])
return {redis.call('HINCRBY', KEYS[1], 'version', 1), ARGV[1]}
"""

# KEYS: chain. ARGV: the new config. Returns the new version.
_PUBLISH = """
redis.call('HSET', KEYS[1], 'config', ARGV[1])
return redis.call('HINCRBY', KEYS[1], 'version', 1)
"""


def as_json(config: ChainConfig, surrogate_path: str | None) -> str:
    return json.dumps(
        {
            "chain": list(config.chain),
            "surrogate_min_confidence": config.surrogate_min_confidence,
            "mode": config.mode,
            "surrogate_path": surrogate_path,
        },
        sort_keys=True,
    )


class SharedChain:
    """One replica's view of the stored chain configuration, kept current by a task."""

    def __init__(self, store: RedisStore, chain: AnswerChain) -> None:
        self.store = store
        self.chain = chain
        self.key = key("chain")
        self.version = 0  # of the configuration installed here; 0: none from the store yet
        self._adopt = store.script(_ADOPT)
        self._publish = store.script(_PUBLISH)
        self._lock = asyncio.Lock()  # one install at a time (a look and a PUT may race)
        self._task: asyncio.Task[None] | None = None

    def _surrogate_path(self) -> str | None:
        link = self.chain.links.get("surrogate")
        current = link.current if isinstance(link, SurrogateLink) else None
        return str(current.path) if current is not None else None

    async def start(self) -> None:
        """Adopt the stored configuration (or store the environment's), then follow it."""
        env = as_json(self.chain.config, self._surrogate_path())
        try:
            version, raw = await self.store.arun(
                "reading the chain", lambda c: self._adopt(keys=[self.key], args=[env], client=c)
            )
        except StoreUnavailable as exc:
            log.error("starting with the environment's chain: %s", exc)
        else:
            await self._install(int(version), raw)
        self._task = asyncio.create_task(self._follow(), name="chain-follower")

    async def refresh(self) -> None:
        """Install the stored configuration now if it is newer than this replica's."""
        try:
            got = await self.store.arun(
                "reading the chain", lambda c: c.hmget(self.key, ["version", "config"])
            )
        except StoreUnavailable:
            return  # this replica keeps serving what it has; said once by the store
        version, raw = got
        if version is not None and int(version) > self.version and raw is not None:
            await self._install(int(version), raw)

    async def check_writable(self) -> None:
        """Raise StoreUnavailable (StoreRefused) unless the store takes a write now: a write
        that changes nothing (the version raised by 0), so that a change the store could not
        take is refused before anything of it is made here."""
        await self.store.arun("changing the chain", lambda c: c.hincrby(self.key, "version", 0))

    async def publish(self, config: ChainConfig, surrogate_path: str | None) -> None:
        """Store ``config`` (already checked here) for every replica and install it here."""
        raw = as_json(config, surrogate_path or self._surrogate_path())
        async with self._lock:
            version = await self.store.arun(
                "storing the chain", lambda c: self._publish(keys=[self.key], args=[raw], client=c)
            )
            self.version = int(version)
            if config != self.chain.config:
                self.chain.swap(config)

    async def _install(self, version: int, raw: bytes | str) -> None:
        async with self._lock:
            if version <= self.version:
                return
            self.version = version
            try:
                record: dict[str, Any] = json.loads(raw)
                config = ChainConfig(
                    chain=tuple(record["chain"]),
                    surrogate_min_confidence=float(record["surrogate_min_confidence"]),
                    mode=record["mode"],
                )
            except (ConfigError, KeyError, TypeError, ValueError) as exc:
                log.error("ignoring stored chain configuration %d: %s", version, exc)
                return
            path = record.get("surrogate_path")
            link = self.chain.links.get("surrogate")
            if path and isinstance(link, SurrogateLink) and path != self._surrogate_path():
                try:
                    await link.load_off_loop(Path(path))
                except ModelRefused as exc:  # logged by the link; the chain still changes
                    log.error(
                        "stored chain %d names a model this replica refuses: %s", version, exc
                    )
            if config != self.chain.config:
                self.chain.swap(config)

    async def _follow(self) -> None:
        while True:
            await asyncio.sleep(POLL_S)
            try:
                await self.refresh()
            except Exception:  # pragma: no cover - a bug must not stop the following
                log.exception("following the stored chain failed")

    async def aclose(self) -> None:
        if self._task is not None:
            self._task.cancel()
            await asyncio.gather(self._task, return_exceptions=True)
            self._task = None
