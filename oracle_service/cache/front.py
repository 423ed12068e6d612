"""The answer cache: a bounded memory front over an answer store, and the writes to it.

Keys are prompt ids (``sha256(model, variant, text)``), so an answer is only ever served for the
exact prompt and model that produced it. A small in-process LRU sits in front of the store
(:class:`~oracle_service.cache.protocol.AnswerStore`: the diskcache of the cache directory, or
the shared store's hash): entries never change once written (one prompt, one answer), so the
copy cannot go stale.

A cache directory that cannot be opened (missing and not creatable, read-only, corrupt) is
logged and the cache reports itself unavailable: the service still starts and answers without
it. Writes are best effort: one refused by a full disk is counted (``AnswerCache.full_disk``)
and logged at most once a minute, and the answer is still given.

Writes. :meth:`AnswerCache.set` puts the answer in the memory front at once. An answer that
cost money (an LLM's) in the diskcache is committed before ``set`` returns (one short local
transaction: a crash right after the answer was given must not lose it). Every other write is
handed to a writer task on the event loop, which sends what was handed to it since its last
write as one transaction (one command to Redis): a burst of answers (a ``/label`` job answering
thousands of items) is written many to a transaction, and no Redis command holds the loop; such
an answer is in the store a moment later, and a crash in between loses it there (the heuristic
gives it again; with the shared store, an LLM answer is asked again). Within
:meth:`AnswerCache.batched` (the label worker's pages) the block's writes go to the store at its
end, in one transaction, before the block is done.
"""

from __future__ import annotations

import asyncio
import contextvars
import logging
import time
from collections import OrderedDict
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from pathlib import Path

from oracle_service.cache.embedded import DiskAnswers
from oracle_service.cache.protocol import RECOMPUTABLE_SOURCES, AnswerRecord, AnswerStore
from oracle_service.contract.schemas import Action
from oracle_service.errors import StoreUnavailable
from oracle_service.links.base import Answer
from oracle_service.storage import DiskFullNotice, is_disk_full, without_paths

log = logging.getLogger(__name__)

WRITE_BATCH = 512  # records per write, at most
COUNT_EVERY_S = 1.0  # [s] between two counts of the store for the status line

_batch: contextvars.ContextVar[dict[str, AnswerRecord] | None] = contextvars.ContextVar(
    "batch", default=None
)


class AnswerCache:
    """prompt_id → answer, in a store with a bounded in-memory front."""

    def __init__(
        self, directory: Path, memory_entries: int = 65536, shared: AnswerStore | None = None
    ) -> None:
        """The diskcache in ``directory``, or ``shared`` (the store's answers) in its place; a
        shared store is never unusable (a Redis that does not answer makes misses and lost
        writes, and the cache is back when Redis is)."""
        self.directory = Path(directory)
        self.memory_entries = memory_entries
        self._memory: OrderedDict[str, Answer] = OrderedDict()
        self.error: str | None = None
        self.hits = 0
        self.misses = 0
        self.entries = 0  # stored answers, as last counted (for the status line)
        self.full_disk = DiskFullNotice("answers to the cache", log)
        self._pending: dict[str, AnswerRecord] = {}  # handed to the writer, not yet sent
        self._writer: asyncio.Task[None] | None = None
        self._counting: asyncio.Task[None] | None = None
        self._counted = -COUNT_EVERY_S
        self._store: AnswerStore | None = shared
        if shared is not None:
            return
        try:
            self._store = DiskAnswers(self.directory)
        except Exception as exc:  # any failure here must not stop the service
            # The status (GET /ready, /backend) names no path; the log does.
            self.error = f"the cache directory is unusable: {type(exc).__name__}: " + (
                without_paths(exc)
            )
            log.error(
                "cache directory %s unusable: %r; answering without the cache", self.directory, exc
            )

    @property
    def available(self) -> bool:
        return self._store is not None

    @property
    def where(self) -> str:
        """Where the answers are kept, for status lines (a shared store says if it is away)."""
        return self._store.where if self._store is not None else "no store"

    def count_soon(self) -> None:
        """Count the stored answers (into :attr:`entries`) in the background, at most once a
        second: the status line is synchronous, the count may be a round trip."""
        now = time.monotonic()
        if self._store is None or now - self._counted < COUNT_EVERY_S:
            return
        try:
            loop = asyncio.get_running_loop()
        except RuntimeError:
            return
        if self._counting is None or self._counting.done():
            self._counted = now
            self._counting = loop.create_task(self._count(self._store))

    async def _count(self, store: AnswerStore) -> None:
        try:
            self.entries = await store.count()
        except StoreUnavailable:
            pass  # said by the store; the last count stands
        except Exception as exc:
            log.warning("counting the cache's answers failed: %s", exc)

    async def aget_many(self, keys: list[str]) -> list[Answer | None]:
        """The answer of each key, or None; what the memory front lacks is read from the store
        at once (one round trip, however many keys)."""
        found, missing = self._front(keys)
        if not missing or self._store is None:
            return found
        wanted = [keys[i] for i in missing]
        try:
            records = await self._store.get_many(wanted)
        except Exception as exc:
            log.warning("cache read of %d keys failed: %s", len(missing), exc)
            return found
        for i, record in zip(missing, records, strict=True):
            found[i] = self._answer(keys[i], record)
        return found

    def cached(self, key: str) -> Answer | None:
        """What the memory front holds for ``key`` (no store read)."""
        return self._memory.get(key)

    def _front(self, keys: list[str]) -> tuple[list[Answer | None], list[int]]:
        """What the memory front holds of ``keys``, and the places of those it lacks."""
        found: list[Answer | None] = [self._memory.get(k) for k in keys]
        for i, answer in enumerate(found):
            if answer is not None:
                self._memory.move_to_end(keys[i])
        return found, [i for i, answer in enumerate(found) if answer is None]

    def _answer(self, key: str, record: AnswerRecord | None) -> Answer | None:
        """The answer a stored record holds (remembered in front), or None."""
        if record is None:
            return None
        try:
            answer = Answer(
                action=Action(record["action"]),
                confidence=record["confidence"],
                rationale=record["rationale"],
                source=record["source"],
                model=record["model"],
            )
        except ValueError as exc:
            log.warning("ignoring malformed cache entry %s: %s", key, exc)
            return None
        self._remember(key, answer)
        return answer

    def set(self, key: str, answer: Answer) -> None:
        """Remember ``answer`` now and write it to the store soon (never waits; on the loop)."""
        self._remember(key, answer)
        if self._store is None:
            return
        record = AnswerRecord(
            action=int(answer.action),
            confidence=answer.confidence,
            rationale=answer.rationale,
            source=answer.source,
            model=answer.model,
            created=time.time(),
        )
        batch = _batch.get()
        if batch is not None:
            batch[key] = record
            return
        if isinstance(self._store, DiskAnswers) and answer.source not in RECOMPUTABLE_SOURCES:
            try:
                self._store.write_now({key: record})
            except Exception as exc:
                self._lost(key, exc)
            return
        self._pending[key] = record
        if self._writer is None or self._writer.done():
            self._writer = asyncio.get_running_loop().create_task(
                self._write_behind(self._store), name="cache-writer"
            )

    async def _write_behind(self, store: AnswerStore) -> None:
        """The writer: what was handed over since its last write, up to WRITE_BATCH at once."""
        while self._pending:
            await asyncio.sleep(0)  # let the turn's other answers join this write
            keys = list(self._pending)[:WRITE_BATCH]
            records = {k: self._pending.pop(k) for k in keys}
            await self._put(store, records)

    async def _put(self, store: AnswerStore, records: dict[str, AnswerRecord]) -> None:
        try:
            await store.put_many(records)
        except Exception as exc:
            self._lost(next(iter(records)), exc)

    @asynccontextmanager
    async def batched(self) -> AsyncIterator[None]:
        """The writes asked for within the block go to the store at its end, in one
        transaction, before the block is done (a commit the store cannot take is a lost write
        like any other)."""
        pending: dict[str, AnswerRecord] = {}
        token = _batch.set(pending)
        try:
            yield
        finally:
            _batch.reset(token)
        if pending and self._store is not None:
            await self._put(self._store, pending)

    async def flush(self) -> None:
        """Wait until what was handed to the writer is written (tests, shutdown)."""
        while self._writer is not None and not self._writer.done():
            await asyncio.shield(self._writer)

    def _lost(self, key: str, exc: Exception) -> None:
        if is_disk_full(exc):  # every request would say it again: say it once a minute
            self.full_disk.lost_write(exc)
        else:
            log.warning("cache write failed for %s: %s", key, exc)

    def _remember(self, key: str, answer: Answer) -> None:
        if self.memory_entries <= 0:
            return
        self._memory[key] = answer
        self._memory.move_to_end(key)
        while len(self._memory) > self.memory_entries:
            self._memory.popitem(last=False)

    async def aclose(self) -> None:
        """Write what waits, then close the store."""
        await self.flush()
        if self._counting is not None:
            self._counting.cancel()
            await asyncio.gather(self._counting, return_exceptions=True)
        if self._store is not None:
            await self._store.aclose()
