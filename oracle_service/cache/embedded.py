"""The embedded answer store: a :class:`diskcache.Cache` in the cache directory.

:class:`DiskAnswers` satisfies :class:`~oracle_service.cache.protocol.AnswerStore`. diskcache is
SQLite underneath, persistent across restarts and safe to share between processes: every oracle
process on one cache directory serves the answers of all. Its lookups and its count **complete
inline** (local SQLite reads, a fraction of a millisecond); a write commits in a worker thread,
since a commit now and then waits for the disk (a checkpoint), except :meth:`DiskAnswers.write_now`
(an answer that cost money, written before it is returned: a crash right after must not lose it).
"""

from __future__ import annotations

import asyncio
import time
from collections.abc import Mapping, Sequence
from pathlib import Path

from oracle_service.cache.protocol import AnswerRecord, as_record

PROBE = "__probe__"  # the one entry that is not an answer


class DiskAnswers:
    """prompt id → answer record, in diskcache under ``directory``."""

    where = "diskcache in the cache directory"

    def __init__(self, directory: Path) -> None:
        """Raises what makes the directory unusable (missing and not creatable, read-only,
        corrupt): a write proves it, as read-only mounts open fine and then fail."""
        import diskcache

        directory = Path(directory)
        directory.mkdir(parents=True, exist_ok=True)
        self._disk = diskcache.Cache(str(directory), eviction_policy="none")
        try:
            self._disk.set(PROBE, time.time())
        except BaseException:
            self._disk.close()
            raise

    async def get_many(self, keys: Sequence[str]) -> list[AnswerRecord | None]:
        return [as_record(key, self._disk.get(key)) for key in keys]

    async def put_many(self, records: Mapping[str, AnswerRecord]) -> None:
        if records:
            await asyncio.to_thread(self._write, dict(records))

    def write_now(self, records: dict[str, AnswerRecord]) -> None:
        """Commit ``records`` before returning (inline: one short local transaction)."""
        self._write(records)

    def _write(self, records: dict[str, AnswerRecord]) -> None:
        with self._disk.transact():
            for key, record in records.items():
                self._disk.set(key, dict(record))

    async def count(self) -> int:
        return max(len(self._disk) - 1, 0)

    async def aclose(self) -> None:
        self._disk.close()
