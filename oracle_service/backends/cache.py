"""The ``cache`` link: answers it has seen before, kept on disk.

The store is a :class:`diskcache.Cache` (SQLite underneath), which is persistent across
restarts and safe to share between processes. Keys are prompt ids
(``sha256(model, variant, text)``), so an answer is only ever served for the exact prompt and
model that produced it. A small in-process LRU sits in front of the disk: entries never change
once written (one prompt, one answer), so the copy cannot go stale.

A cache directory that cannot be opened (missing and not creatable, read-only, corrupt) is
logged and the link reports itself unavailable: the service still starts and answers without it.
Writes are best effort: one refused by a full disk is counted (``AnswerCache.full_disk``) and
logged at most once a minute, and the answer is still given.

Deferred writes. A write is one SQLite transaction, now and then with a checkpoint that waits
for the disk: fine for a request, not for a ``/label`` job that answers thousands of items in
the event loop. Code that runs inside :func:`deferring_writes` (a label job's workers) has its
heuristic answers written by a background thread, many to a transaction; they are in the
in-memory front at once, on disk a moment later (a crash may lose the last of them: the
heuristic gives them again). LLM answers are always written at once: they cost money.
"""

from __future__ import annotations

import contextvars
import logging
import queue
import threading
import time
from collections import OrderedDict
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from oracle_service.backends.base import Answer, Link, Pass, Query
from oracle_service.schemas import Action, LinkStatus
from oracle_service.storage import DiskFullNotice, is_disk_full, without_paths

log = logging.getLogger(__name__)

#: Sources whose answers cost nothing to give again: their writes may be deferred.
RECOMPUTABLE_SOURCES = frozenset({"heuristic"})
WRITE_BATCH = 512  # deferred writes per transaction, at most

_deferring: contextvars.ContextVar[bool] = contextvars.ContextVar("deferring", default=False)
_batch: contextvars.ContextVar[list[tuple[str, dict[str, Any]]] | None] = contextvars.ContextVar(
    "batch", default=None
)


@contextmanager
def deferring_writes() -> Iterator[None]:
    """Within the block (and the tasks it starts), recomputable answers are written later."""
    token = _deferring.set(True)
    try:
        yield
    finally:
        _deferring.reset(token)


class AnswerCache:
    """prompt_id → answer, on disk with a bounded in-memory front."""

    def __init__(self, directory: Path, memory_entries: int = 65536, shared: Any = None) -> None:
        """``shared``: the store's answers (:class:`~oracle_service.redis_cache.SharedAnswers`)
        in place of the diskcache in ``directory``; it is never unusable (a Redis that does not
        answer makes misses and lost writes, and the cache is back when Redis is)."""
        self.directory = Path(directory)
        self.memory_entries = memory_entries
        self._memory: OrderedDict[str, Answer] = OrderedDict()
        self._disk: Any = None
        self.error: str | None = None
        self.hits = 0
        self.misses = 0
        self.full_disk = DiskFullNotice("answers to the cache", log)
        self._queue: queue.SimpleQueue[tuple[str, dict[str, Any]] | None] = queue.SimpleQueue()
        self._writer: threading.Thread | None = None
        self._shared = shared
        self._probes = 1  # entries that are not answers (the probe key)
        if shared is not None:
            self._disk, self._probes = shared, 0
            return
        try:
            import diskcache

            self.directory.mkdir(parents=True, exist_ok=True)
            disk = diskcache.Cache(str(self.directory), eviction_policy="none")
            # A write proves the directory is usable (read-only mounts open fine, then fail).
            disk.set("__probe__", time.time())
            self._disk = disk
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
        return self._disk is not None

    @property
    def where(self) -> str:
        """Where the answers are kept, for status lines (a shared store says if it is away)."""
        return (
            self._shared.where if self._shared is not None else "diskcache in the cache directory"
        )

    def __len__(self) -> int:
        if self._disk is None:
            return 0
        return max(len(self._disk) - self._probes, 0)

    def get(self, key: str) -> Answer | None:
        answer = self._memory.get(key)
        if answer is not None:
            self._memory.move_to_end(key)
            return answer
        if self._disk is None:
            return None
        try:
            record = self._disk.get(key)
        except Exception as exc:
            log.warning("cache read failed for %s: %s", key, exc)
            return None
        return self._answer(key, record)

    def get_many(self, keys: list[str]) -> list[Answer | None]:
        """:meth:`get` of each key; what the memory front lacks is read from the store at once
        (one round trip to a shared store, however many keys)."""
        found, missing = self._front(keys)
        if not missing or self._disk is None:
            return found
        if not hasattr(self._disk, "get_many"):
            return [found[i] if found[i] is not None else self.get(k) for i, k in enumerate(keys)]
        try:
            records = self._disk.get_many([keys[i] for i in missing])
        except Exception as exc:
            log.warning("cache read of %d keys failed: %s", len(missing), exc)
            return found
        return self._fill(keys, found, missing, records)

    async def aget_many(self, keys: list[str]) -> list[Answer | None]:
        """:meth:`get_many` for the event loop: a shared store is read without blocking it
        (its ``aget_many``); the diskcache, a local SQLite read, as :meth:`get_many` reads it."""
        reader = getattr(self._disk, "aget_many", None)
        if reader is None:
            return self.get_many(keys)
        found, missing = self._front(keys)
        if not missing:
            return found
        try:
            records = await reader([keys[i] for i in missing])
        except Exception as exc:
            log.warning("cache read of %d keys failed: %s", len(missing), exc)
            return found
        return self._fill(keys, found, missing, records)

    def _front(self, keys: list[str]) -> tuple[list[Answer | None], list[int]]:
        """What the memory front holds of ``keys``, and the places of those it lacks."""
        found: list[Answer | None] = [self._memory.get(k) for k in keys]
        for i, answer in enumerate(found):
            if answer is not None:
                self._memory.move_to_end(keys[i])
        return found, [i for i, answer in enumerate(found) if answer is None]

    def _fill(
        self, keys: list[str], found: list[Answer | None], missing: list[int], records: list[Any]
    ) -> list[Answer | None]:
        for i, record in zip(missing, records, strict=True):
            found[i] = self._answer(keys[i], record)
        return found

    def _answer(self, key: str, record: Any) -> Answer | None:
        """The answer a stored record holds (remembered in front), or None."""
        if record is None:
            return None
        try:
            answer = Answer(
                action=Action(record["action"]),
                confidence=float(record["confidence"]),
                rationale=record.get("rationale"),
                source=str(record.get("source", "")),
                model=str(record.get("model", "")),
            )
        except (KeyError, TypeError, ValueError) as exc:
            log.warning("ignoring malformed cache entry %s: %s", key, exc)
            return None
        self._remember(key, answer)
        return answer

    def set(self, key: str, answer: Answer) -> None:
        self._remember(key, answer)
        if self._disk is None:
            return
        record = {
            "action": int(answer.action),
            "confidence": answer.confidence,
            "rationale": answer.rationale,
            "source": answer.source,
            "model": answer.model,
            "created": time.time(),
        }
        batch = _batch.get()
        if batch is not None:
            batch.append((key, record))
            return
        if _deferring.get() and answer.source in RECOMPUTABLE_SOURCES:
            if self._writer is None:
                self._writer = threading.Thread(
                    target=self._write_behind, name="cache-writer", daemon=True
                )
                self._writer.start()
            self._queue.put((key, record))
            return
        try:
            self._disk.set(key, record)
        except Exception as exc:
            self._lost(key, exc)

    @contextmanager
    def batched(self) -> Iterator[None]:
        """The disk writes asked for within the block are made at its end, in one short
        transaction: the block's own work holds no lock on the cache (a commit the disk cannot
        take is a lost write like any other)."""
        pending: list[tuple[str, dict[str, Any]]] = []
        token = _batch.set(pending)
        try:
            yield
        finally:
            _batch.reset(token)
        if not pending or self._disk is None:
            return
        try:
            with self._disk.transact():
                for key, record in pending:
                    self._disk.set(key, record)
        except Exception as exc:
            self._lost(pending[0][0], exc)

    def _lost(self, key: str, exc: Exception) -> None:
        if is_disk_full(exc):  # every request would say it again: say it once a minute
            self.full_disk.lost_write(exc)
        else:
            log.warning("cache write failed for %s: %s", key, exc)

    def _write_behind(self) -> None:
        """The background writer: what is queued, up to WRITE_BATCH to a transaction."""
        while True:
            first = self._queue.get()
            batch = [first]
            while batch[-1] is not None and len(batch) < WRITE_BATCH:
                try:
                    batch.append(self._queue.get_nowait())
                except queue.Empty:
                    break
            entries = [entry for entry in batch if entry is not None]
            if entries:
                try:
                    with self._disk.transact():
                        for key, record in entries:
                            self._disk.set(key, record)
                except Exception as exc:
                    self._lost(entries[0][0], exc)
            if len(entries) < len(batch):  # the close() sentinel: all before it is written
                return

    def _remember(self, key: str, answer: Answer) -> None:
        if self.memory_entries <= 0:
            return
        self._memory[key] = answer
        self._memory.move_to_end(key)
        while len(self._memory) > self.memory_entries:
            self._memory.popitem(last=False)

    def close(self) -> None:
        if self._writer is not None:
            self._queue.put(None)
            self._writer.join()
            self._writer = None
        if self._disk is not None:
            self._disk.close()


class CacheLink(Link):
    name = "cache"

    def __init__(self, store: AnswerCache) -> None:
        self.store = store

    @property
    def available(self) -> bool:
        return self.store.available

    def status(self) -> LinkStatus:
        if not self.store.available:
            return LinkStatus(available=False, detail=self.store.error or "no cache")
        return LinkStatus(available=True, detail=f"{self.store.where}, {len(self.store)} entries")

    async def answer(self, query: Query) -> Answer | Pass:
        (answer,) = await self.store.aget_many([query.prompt_id])
        if answer is None:
            self.store.misses += 1
            return Pass(reason="miss")
        self.store.hits += 1
        return answer

    async def answer_many(self, queries: list[Query]) -> list[Answer | Pass]:
        answers = await self.store.aget_many([query.prompt_id for query in queries])
        hits = sum(answer is not None for answer in answers)
        self.store.hits += hits
        self.store.misses += len(answers) - hits
        return [answer if answer is not None else Pass(reason="miss") for answer in answers]

    async def aclose(self) -> None:
        self.store.close()
