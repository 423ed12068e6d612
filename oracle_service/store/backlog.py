"""Writes that must reach the shared store, kept in memory while it is away and replayed in order
once it answers: :class:`Backlog`, on the event loop (the ledger's settlements, the single-flight
locks' give-backs, the answers that cost money).

Each entry is an idempotent command (a script keyed by an id of its own), so replaying one
whose first try Redis applied before the connection dropped changes nothing.
"""

from __future__ import annotations

import asyncio
import collections
import logging
from typing import TYPE_CHECKING

from oracle_service.errors import StoreUnavailable
from oracle_service.store.connection import Command, RedisStore

if TYPE_CHECKING:
    pass

log = logging.getLogger(__name__)


class Backlog:
    """Writes that must reach the store (settlements, answers that cost money, lock give-backs),
    kept in memory while it is away and replayed in order by a task on the event loop once it
    answers.

    Each entry is an idempotent command (a script keyed by an id of its own), so replaying one
    whose first try Redis applied before the connection dropped changes nothing. What is still
    here when the process dies is lost; for the ledger that is safe (the reservation stays in
    the store and becomes uncertain spend when the heartbeat of this replica expires).
    """

    def __init__(self, store: RedisStore, what: str, limit: int = 100_000) -> None:
        self.store = store
        self.what = what
        self.limit = limit  # entries kept at most; beyond, the oldest is dropped (and logged)
        self._entries: collections.deque[tuple[str, Command[object]]] = collections.deque()
        self._task: asyncio.Task[None] | None = None
        self._wake: asyncio.Event | None = None
        self.dropped = 0

    def __len__(self) -> int:
        return len(self._entries)

    def add(self, what: str, command: Command[object]) -> None:
        """Keep ``command`` for later (never waits; on the event loop)."""
        if len(self._entries) >= self.limit:
            lost, _ = self._entries.popleft()
            self.dropped += 1
            log.error("%s backlog full: %s dropped", self.what, lost)
        self._entries.append((what, command))
        if self._task is None or self._task.done():
            self._wake = asyncio.Event()
            self._task = asyncio.get_running_loop().create_task(
                self._replay_loop(), name=f"{self.what}-backlog"
            )
        elif self._wake is not None:
            self._wake.set()

    async def replay(self) -> int:
        """Run what waits, oldest first, until the store refuses; returns how many remain."""
        while self._entries:
            what, command = self._entries[0]
            try:
                await self.store.arun(what, command)
            except StoreUnavailable:
                return len(self._entries)
            except Exception:
                log.exception("%s: %s failed and is dropped", self.what, what)
            self._entries.popleft()
        return 0

    async def _replay_loop(self) -> None:
        while self._entries:
            if self._wake is not None:
                self._wake.clear()
                try:
                    async with asyncio.timeout(self.store.retry_interval):
                        await self._wake.wait()
                except TimeoutError:
                    pass
            if await self.replay() == 0:
                log.info("%s backlog replayed", self.what)

    async def aclose(self, timeout: float = 5.0) -> None:
        """Replay what can be within ``timeout`` seconds; say what could not."""
        task, self._task = self._task, None
        if task is not None:
            task.cancel()
            await asyncio.gather(task, return_exceptions=True)
        loop = asyncio.get_running_loop()
        deadline = loop.time() + timeout
        while self._entries and loop.time() < deadline:
            if await self.replay() == 0:
                break
            await asyncio.sleep(self.store.retry_interval)
        if self._entries:
            log.error(
                "%d %s writes not made: %s is unreachable", len(self), self.what, self.store.where
            )
