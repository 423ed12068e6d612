"""The embedded teacher queue: in this process's memory.

:class:`LocalTeacherQueue` satisfies :class:`~oracle_service.teacher.protocol.TeacherQueue`
with no I/O at all: an offer's outcome is known at once (its future is done when
:meth:`~LocalTeacherQueue.offer` returns). The queue is

* **bounded** (``ORACLE_ASYNC_QUEUE_SIZE``): when it is full, an offer that is more uncertain
  than the least uncertain item waiting evicts it; otherwise the offer is dropped;
* **deduplicated** by the link and ``prompt_id``: a prompt waiting or being asked is not queued
  twice (the offer counts as a duplicate);
* **prioritised** by the stand-in's uncertainty, ``1 - margin`` of the surrogate (top class
  probability minus the second), most uncertain first; without a surrogate every item has the
  same priority and the oldest goes first (the rule, and the backlog that keeps it, are
  :mod:`oracle_service.teacher.order`'s);
* **paced**: at most ``ORACLE_ASYNC_CALLS_PER_WINDOW`` asks start in any
  ``ORACLE_ASYNC_WINDOW_S`` seconds (unset: no pacing beyond the concurrency limit). The oracle
  cannot know how long the training runs are; whoever sets the budget sets the pace;
* **held while the budget is spent**: when the shared ledger has no call or dollar left, nothing
  is popped (the queue keeps its most uncertain items, evicting as usual) until ``PUT /budget``
  raises the limit; the ledger is read again every
  :data:`~oracle_service.teacher.asking.BUDGET_POLL_S` seconds.

What a crash loses: the items still waiting, at most the queue (they live in this process's
memory; with ``ORACLE_STORE`` the queue is shared in Redis instead and a crash loses only the
asks in flight: :mod:`oracle_service.teacher.redis`). Never the ledger (every call is reserved
in it before it goes out and settled after, as for inline calls; a call in flight when the
process dies is counted as maybe billed), nor a line of the distillation log (each answer is
appended as it arrives).
"""

from __future__ import annotations

import asyncio
import itertools
import time
from collections import deque
from dataclasses import dataclass

from oracle_service.links.base import Link, Query
from oracle_service.metrics import Metrics
from oracle_service.teacher.asking import Asker, Item, QueueOptions
from oracle_service.teacher.order import Backlog
from oracle_service.teacher.protocol import BudgetReader, Outcome, QueueView, Store


@dataclass(slots=True)
class OfferCounts:
    """What happened to the offers since the start (monotonic counters)."""

    queued: int = 0  # offers accepted
    duplicates: int = 0  # offers of a prompt already waiting or being asked
    dropped: int = 0  # offers refused because the queue was full of more uncertain items
    evicted: int = 0  # waiting items pushed out by a more uncertain offer


class LocalTeacherQueue:
    """The teacher queue in memory: :meth:`offer` on the event loop by the chain, :meth:`run`
    the worker task (started by the service's lifespan, cancelled at shutdown)."""

    def __init__(
        self,
        links: dict[str, Link],
        metrics: Metrics,
        store: Store | None,
        *,
        capacity: int = 10_000,
        concurrency: int = 8,
        calls_per_window: int | None = None,
        window_s: float = 60.0,
        budget: BudgetReader | None = None,
    ) -> None:
        self.options = QueueOptions(capacity, concurrency, calls_per_window, window_s)
        self.metrics = metrics
        self.asker = Asker(links, metrics, store, concurrency, budget)
        self.counts = OfferCounts()
        self._items: dict[str, Item] = {}  # waiting, by key
        self._order: Backlog[str] = Backlog(capacity)  # the waiting keys, in the asking order
        self._seq = itertools.count()
        self._starts: deque[float] = deque()  # monotonic start times of asks in the window
        self._wake = asyncio.Event()
        metrics.queue_depth.set_function(lambda: len(self._items))
        metrics.queue_calls_in_window.set_function(self.calls_in_window)

    @property
    def depth(self) -> int:
        return len(self._items)

    @property
    def in_flight(self) -> int:
        return len(self.asker.asking)

    def offer(self, link: str, query: Query, uncertainty: float) -> asyncio.Future[Outcome]:
        """Queue ``query`` for ``link``; the future (done at once) says ``queued``,
        ``duplicate`` or ``dropped``."""
        done: asyncio.Future[Outcome] = asyncio.get_running_loop().create_future()
        done.set_result(self._offer(link, query, uncertainty))
        return done

    def _offer(self, link: str, query: Query, uncertainty: float) -> Outcome:
        key = self.asker.key_of(link, query)
        if key in self._items or key in self.asker.asking:
            return self._count("duplicate")
        admitted, evicted = self._order.offer(key, uncertainty)
        if not admitted:
            return self._count("dropped")
        if evicted is not None:
            del self._items[evicted]
            self.counts.evicted += 1
            self.metrics.queue_events.labels("evicted").inc()
        self._items[key] = Item(key, link, query, uncertainty, next(self._seq))
        self._wake.set()
        return self._count("queued")

    def _count(self, outcome: Outcome) -> Outcome:
        if outcome == "duplicate":
            self.counts.duplicates += 1
        elif outcome == "dropped":
            self.counts.dropped += 1
        else:
            self.counts.queued += 1
        self.metrics.queue_events.labels(outcome).inc()
        return outcome

    def _pop(self) -> Item | None:
        key = self._order.pop()
        return None if key is None else self._items.pop(key)

    # ------------------------------------------------------------------ pacing

    def calls_in_window(self) -> int:
        """Asks started in the last ``window_s`` seconds."""
        horizon = time.monotonic() - self.options.window_s
        while self._starts and self._starts[0] <= horizon:
            self._starts.popleft()
        return len(self._starts)

    def _pace_wait(self) -> float:
        """[s] until another ask may start (0: now)."""
        pace = self.options.calls_per_window
        if pace is None or self.calls_in_window() < pace:
            return 0.0
        return max(self._starts[0] + self.options.window_s - time.monotonic(), 0.0)

    # ------------------------------------------------------------------ worker

    async def run(self) -> None:
        """Drain the queue forever (until cancelled): wait for an item, a pacing slot and a
        concurrency slot, then ask the most uncertain item waiting at that moment."""
        try:
            while True:
                if not self._items:
                    self._wake.clear()
                    await self._wake.wait()
                    continue
                wait = self._pace_wait()
                if wait > 0:
                    await asyncio.sleep(wait)
                    continue
                if not await self.asker.slot():
                    continue
                item = self._pop()
                if item is None:
                    self.asker.slots.release()
                    continue
                self._starts.append(time.monotonic())
                self.asker.start(item)
        finally:
            await self.asker.stop()

    async def drained(self, timeout: float | None = None) -> bool:
        deadline = None if timeout is None else time.monotonic() + timeout
        while self._items or self.asker.asking:
            if deadline is not None and time.monotonic() >= deadline:
                return False
            await asyncio.sleep(0.01)
        return True

    async def aclose(self) -> None:
        """Nothing to release: the queue is memory."""

    def view(self) -> QueueView:
        c, asks = self.counts, self.asker.counts
        return QueueView(
            held_for_budget=self.asker.held_for_budget,
            depth=self.depth,
            capacity=self.options.capacity,
            in_flight=self.in_flight,
            queued=c.queued,
            duplicates=c.duplicates,
            dropped=c.dropped,
            evicted=c.evicted,
            asked=asks.asked,
            answered=asks.answered,
            failed=dict(asks.failed),
            calls_in_window=self.calls_in_window(),
            calls_per_window=self.options.calls_per_window,
            window_s=self.options.window_s,
        )
