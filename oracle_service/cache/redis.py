"""The answer store in the shared store: every replica serves what any of them was answered.

:class:`SharedAnswers` satisfies :class:`~oracle_service.cache.protocol.AnswerStore`: one Redis
hash, ``answers``, prompt id → the answer's record as JSON. A hash, not a key per answer: its
size is one ``HLEN``, a batch is one ``HMGET``, and the answers are one key to inspect or drop
(``DEL oracle:answers``). Every method awaits Redis through the store's asyncio client: a Redis
that does not answer holds the lookups waiting on it, never the event loop.

Redis away: a lookup is a miss (the chain answers down the line); a write of an answer that is
cheap to give again (the heuristic's) is lost and counted, one that cost money (an LLM's) is
kept in memory and written when Redis answers again
(:class:`~oracle_service.store.backlog.Backlog`).
"""

from __future__ import annotations

import json
import logging
from collections.abc import Awaitable, Mapping, Sequence
from typing import TYPE_CHECKING

from oracle_service.cache.protocol import RECOMPUTABLE_SOURCES, AnswerRecord, as_record
from oracle_service.errors import StoreUnavailable
from oracle_service.store.backlog import Backlog
from oracle_service.store.connection import Client, RedisStore, key

if TYPE_CHECKING:
    from redis.typing import EncodableT

log = logging.getLogger(__name__)


class SharedAnswers:
    """The answers in the Redis hash ``oracle:answers``."""

    def __init__(self, store: RedisStore) -> None:
        self.store = store
        self.key = key("answers")
        self.backlog = Backlog(store, "answer cache")
        self.lost = 0  # writes of recomputable answers lost while Redis was away

    @property
    def where(self) -> str:
        """The store, and why it cannot be used now (unreachable, or refusing writes)."""
        return self.store.error or self.store.where

    async def get_many(self, keys: Sequence[str]) -> list[AnswerRecord | None]:
        wanted = list(keys)
        try:
            raws = await self.store.arun("a cache lookup", lambda c: c.hmget(self.key, wanted))
        except StoreUnavailable:
            return [None] * len(wanted)
        return [_decoded(k, raw) for k, raw in zip(wanted, raws, strict=True)]

    async def put_many(self, records: Mapping[str, AnswerRecord]) -> None:
        if not records:
            return
        mapping: dict[EncodableT, EncodableT] = {
            k: json.dumps(r, separators=(",", ":")) for k, r in records.items()
        }
        what = f"{len(mapping)} answer(s) to the cache"

        def write(c: Client) -> Awaitable[int]:
            return c.hset(self.key, mapping=mapping)

        if len(self.backlog):  # LLM answers already wait: these go after them
            self._keep(what, records)
            return
        try:
            await self.store.arun(what, write)
        except StoreUnavailable:
            self._keep(what, records)

    def _keep(self, what: str, records: Mapping[str, AnswerRecord]) -> None:
        """Answers that cost money wait for Redis; the others are lost (and counted)."""
        costly: dict[EncodableT, EncodableT] = {
            k: json.dumps(r, separators=(",", ":"))
            for k, r in records.items()
            if r["source"] not in RECOMPUTABLE_SOURCES
        }
        self.lost += len(records) - len(costly)
        if costly:
            self.backlog.add(what, lambda c: c.hset(self.key, mapping=costly))

    async def count(self) -> int:
        return int(await self.store.arun("counting answers", lambda c: c.hlen(self.key)))

    async def aclose(self) -> None:
        """Write what waits, for a few seconds at most; the store is closed by its owner."""
        await self.backlog.aclose()


def _decoded(k: str, raw: str | bytes | None) -> AnswerRecord | None:
    if raw is None:
        return None
    try:
        parsed: object = json.loads(raw)
    except ValueError as exc:
        log.warning("ignoring malformed cache entry %s: %s", k, exc)
        return None
    return as_record(k, parsed)
