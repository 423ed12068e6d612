"""The answer store in the shared store: every replica serves what any of them was answered.

:class:`SharedAnswers` satisfies :class:`~oracle_service.cache.protocol.AnswerStore`: one Redis
hash, ``answers``, prompt id → the answer's record as JSON. A hash, not a key per answer: its
size is one ``HLEN``, a batch is one ``HMGET``, and the answers are one key to inspect or drop
(``DEL oracle:answers``). Every method awaits Redis through the store's asyncio client: a Redis
that does not answer holds the lookups waiting on it, never the event loop.

**Lookups ride together.** The lookups that reach the store in one turn of the event loop (the
requests of one read from the sockets, each on its own task) are sent as one ``HMGET``: a
lookup joins the turn's batch, which is sent once the tasks already runnable have run
(``loop.call_soon``), and each lookup gets its own keys' records. On a busy replica that is one
round trip, one command packed and one reply parsed for many requests instead of one each (the
asyncio client spends far more CPU on a command than Redis does); a lone lookup waits for
nothing (its batch is sent as soon as its task yields). A lookup whose request is cancelled
leaves the batch; the others are answered.

Redis away: a lookup is a miss (the chain answers down the line); a write of an answer that is
cheap to give again (the heuristic's) is lost and counted, one that cost money (an LLM's) is
kept in memory and written when Redis answers again
(:class:`~oracle_service.store.backlog.Backlog`).
"""

from __future__ import annotations

import asyncio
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
        #: This turn's lookups: their keys and the future each awaits (see the docstring).
        self._turn: list[tuple[list[str], asyncio.Future[list[str | bytes | None]]]] = []
        self._sending: set[asyncio.Task[None]] = set()  # batches in flight (held: not GC'd)
        self.batches = 0  # HMGETs sent for lookups

    @property
    def where(self) -> str:
        """The store, and why it cannot be used now (unreachable, or refusing writes)."""
        return self.store.error or self.store.where

    async def get_many(self, keys: Sequence[str]) -> list[AnswerRecord | None]:
        wanted = list(keys)
        if not wanted:
            return []
        loop = asyncio.get_running_loop()
        future: asyncio.Future[list[str | bytes | None]] = loop.create_future()
        if not self._turn:
            loop.call_soon(self._send_turn)
        self._turn.append((wanted, future))
        try:
            raws = await future
        except StoreUnavailable:
            return [None] * len(wanted)
        return [_decoded(k, raw) for k, raw in zip(wanted, raws, strict=True)]

    def _send_turn(self) -> None:
        """Send this turn's lookups as one ``HMGET`` (those whose request is gone left out)."""
        turn = [(keys, future) for keys, future in self._turn if not future.done()]
        self._turn = []
        if not turn:
            return
        task = asyncio.get_running_loop().create_task(self._lookup(turn))
        self._sending.add(task)
        task.add_done_callback(self._sending.discard)

    async def _lookup(
        self, turn: list[tuple[list[str], asyncio.Future[list[str | bytes | None]]]]
    ) -> None:
        every = [k for keys, _ in turn for k in keys]
        self.batches += 1
        try:
            raws = await self.store.arun("a cache lookup", lambda c: c.hmget(self.key, every))
        except asyncio.CancelledError:  # the service stops: so do the lookups waiting on it
            for _, future in turn:
                future.cancel()
            raise
        except Exception as exc:  # each lookup raises it (StoreUnavailable: a miss)
            for _, future in turn:
                if not future.done():
                    future.set_exception(exc)
            return
        start = 0
        for keys, future in turn:
            if not future.done():
                future.set_result(raws[start : start + len(keys)])
            start += len(keys)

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
