"""The answer cache in the shared store: every replica serves what any of them was answered.

:class:`SharedAnswers` takes the place of the diskcache under
:class:`~oracle_service.backends.cache.AnswerCache` (which keeps its in-memory front, its
batched and deferred writes): one Redis hash, ``answers``, prompt id → the answer's record as
JSON. A hash, not a key per answer: its size is one ``HLEN``, a batch is one ``HMGET``, and the
answers are one key to inspect or drop (``DEL oracle:answers``). Answers never change once
written (one prompt, one answer), so the memory front of every replica stays valid.

Redis away: a lookup is a miss (the chain answers down the line); a write of an answer that is
cheap to give again (the heuristic's) is lost and counted, one that cost money (an LLM's) is
kept in memory and written when Redis answers again
(:class:`~oracle_service.store.backlog.ThreadBacklog`).
"""

from __future__ import annotations

import json
import logging
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from typing import TYPE_CHECKING, Any

from oracle_service.errors import StoreUnavailable
from oracle_service.store.backlog import ThreadBacklog
from oracle_service.store.connection import RedisStore, key

if TYPE_CHECKING:
    from redis.typing import EncodableT

log = logging.getLogger(__name__)

#: Sources whose answers cost nothing to give again (as ``backends.cache`` says).
_RECOMPUTABLE = frozenset({"heuristic"})


class SharedAnswers:
    """The diskcache-like face (``get``, ``set``, ``transact``, ``len``) of the Redis hash."""

    def __init__(self, store: RedisStore) -> None:
        self.store = store
        self.key = key("answers")
        self.backlog = ThreadBacklog(store, "answer cache")
        self.lost = 0  # writes of recomputable answers lost while Redis was away
        self._pending = threading.local()  # the writes of a transact() block, per thread

    @property
    def where(self) -> str:
        """The store, and why it cannot be used now (unreachable, or refusing writes)."""
        return self.store.error or self.store.where

    def __len__(self) -> int:
        try:
            return int(self.store.run("counting answers", lambda c: c.hlen(self.key)))
        except StoreUnavailable:
            return 0

    def get(self, prompt_id: str) -> dict[str, Any] | None:
        try:
            raw = self.store.run("a cache lookup", lambda c: c.hget(self.key, prompt_id))
        except StoreUnavailable:
            return None
        return _record(prompt_id, raw)

    def get_many(self, prompt_ids: list[str]) -> list[dict[str, Any] | None]:
        try:
            raws = self.store.run("a cache lookup", lambda c: c.hmget(self.key, prompt_ids))
        except StoreUnavailable:
            return [None] * len(prompt_ids)
        return [_record(p, raw) for p, raw in zip(prompt_ids, raws, strict=True)]

    async def aget_many(self, prompt_ids: list[str]) -> list[dict[str, Any] | None]:
        """:meth:`get_many` on the event loop (``redis.asyncio``): a Redis that is slow to
        answer holds the requests that wait on it, not every request of the service."""
        try:
            raws = await self.store.arun("a cache lookup", lambda c: c.hmget(self.key, prompt_ids))
        except StoreUnavailable:
            return [None] * len(prompt_ids)
        return [_record(p, raw) for p, raw in zip(prompt_ids, raws, strict=True)]

    def set(self, prompt_id: str, record: dict[str, Any]) -> None:
        pending = getattr(self._pending, "writes", None)
        if pending is not None:
            pending[prompt_id] = record
            return
        self._write({prompt_id: record})

    @contextmanager
    def transact(self) -> Iterator[None]:
        """The writes of the block go to Redis at its end, in one command."""
        outer = getattr(self._pending, "writes", None)
        if outer is not None:  # nested: the outer block writes them
            yield
            return
        writes: dict[str, dict[str, Any]] = {}
        self._pending.writes = writes
        try:
            yield
        finally:
            self._pending.writes = None
        if writes:
            self._write(writes)

    def _write(self, records: dict[str, dict[str, Any]]) -> None:
        mapping = {p: json.dumps(r, separators=(",", ":")) for p, r in records.items()}
        what = f"{len(mapping)} answer(s) to the cache"

        def write(client: Any) -> Any:
            return client.hset(self.key, mapping=mapping)

        if len(self.backlog):  # LLM answers already wait: these go after them
            self._keep(what, records, mapping)
            return
        try:
            self.store.run(what, write)
        except StoreUnavailable:
            self._keep(what, records, mapping)

    def _keep(self, what: str, records: dict[str, Any], mapping: dict[str, str]) -> None:
        """Answers that cost money wait for Redis; the others are lost (and counted)."""
        costly: dict[EncodableT, EncodableT] = {
            p: mapping[p] for p, r in records.items() if r.get("source") not in _RECOMPUTABLE
        }
        self.lost += len(mapping) - len(costly)
        if costly:
            self.backlog.add(what, lambda c: c.hset(self.key, mapping=costly))

    def close(self) -> None:
        self.backlog.close()


def _record(prompt_id: str, raw: bytes | str | None) -> dict[str, Any] | None:
    if raw is None:
        return None
    try:
        record = json.loads(raw)
    except ValueError as exc:
        log.warning("ignoring malformed cache entry %s: %s", prompt_id, exc)
        return None
    return record if isinstance(record, dict) else None
