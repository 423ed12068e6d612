"""The answer store's protocol: prompt id → the answer a teacher gave for it, shared by every
process (replica) that serves the same answers.

Answers never change once written (one prompt, one answer), so a reader may keep any it read
(:class:`~oracle_service.cache.front.AnswerCache` keeps a bounded memory front of them).

Two implementations, each used through this protocol alone:

* :class:`~oracle_service.cache.embedded.DiskAnswers`, a diskcache in the cache directory:
  :meth:`~AnswerStore.get_many` and :meth:`~AnswerStore.count` complete inline (local SQLite
  reads); :meth:`~AnswerStore.put_many` commits in a worker thread (a commit may wait for the
  disk);
* :class:`~oracle_service.cache.redis.SharedAnswers`, one hash in the shared store
  (``ORACLE_STORE``): every method awaits Redis through the asyncio client.

Errors: a lookup never raises for a store that cannot answer: the embedded one raises the read
error (the cache logs it, a miss), the shared one answers misses while Redis is away. A write the
embedded store cannot make raises (a full disk: ``sqlite3.OperationalError`` or ``OSError``
with ``ENOSPC``; the cache counts it, best effort); the shared one never raises for Redis away:
an answer that cost money waits in memory for Redis, a recomputable one is lost and counted.
:meth:`~AnswerStore.count` of the shared store raises
:class:`~oracle_service.errors.StoreUnavailable` while Redis is away.
"""

from __future__ import annotations

import logging
from collections.abc import Mapping, Sequence
from typing import Protocol, TypedDict

log = logging.getLogger(__name__)

#: Sources whose answers cost nothing to give again (the heuristic's).
RECOMPUTABLE_SOURCES = frozenset({"heuristic"})


class AnswerRecord(TypedDict):
    """An answer as stored (JSON in Redis, a pickled dict in diskcache)."""

    action: int
    confidence: float
    rationale: str | None
    source: str
    model: str
    created: float


def as_record(key: str, raw: object) -> AnswerRecord | None:
    """``raw`` read from a store, checked: None for nothing, or (logged) for a malformed entry."""
    if raw is None:
        return None
    try:
        if not isinstance(raw, dict):
            raise TypeError(f"a {type(raw).__name__}, not a record")
        rationale = raw.get("rationale")
        return AnswerRecord(
            action=int(raw["action"]),
            confidence=float(raw["confidence"]),
            rationale=None if rationale is None else str(rationale),
            source=str(raw.get("source", "")),
            model=str(raw.get("model", "")),
            created=float(raw.get("created", 0.0)),
        )
    except (KeyError, TypeError, ValueError) as exc:
        log.warning("ignoring malformed cache entry %s: %s", key, exc)
        return None


class AnswerStore(Protocol):
    """Where the cache's answers live beyond this process's memory."""

    @property
    def where(self) -> str:
        """Where the answers are kept, for status lines (a shared store says if it is away)."""
        ...

    async def get_many(self, keys: Sequence[str]) -> list[AnswerRecord | None]:
        """The record of each key (None: not stored), in order; one round trip for all."""
        ...

    async def put_many(self, records: Mapping[str, AnswerRecord]) -> None:
        """Store ``records`` (key → record) in one transaction (one command)."""
        ...

    async def count(self) -> int:
        """How many answers are stored."""
        ...

    async def aclose(self) -> None:
        """Write what waits (a shared store: for a few seconds at most) and let go."""
        ...
