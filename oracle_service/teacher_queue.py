"""The asynchronous teacher: observations the LLM is asked about in the background.

In the chain's ``async`` mode (``ORACLE_CHAIN_MODE=async`` or ``PUT /backend`` with
``"mode": "async"``) a request that reaches an LLM link is not sent to it while the trainer
waits: it is answered at once by a stand-in (the surrogate's guess, or the heuristic's where no
surrogate is loaded; the response says ``deferred: true``) and its query is offered to this
queue. A worker task drains the queue into the LLM link, under the link's own budget ledger,
concurrency limit, retries and single-flight, and writes every answer to the answer cache (so
the next request for that prompt is a cache hit) and, through the link, to the distillation log.

The queue is

* **bounded** (``ORACLE_ASYNC_QUEUE_SIZE``): when it is full, an offer that is more uncertain
  than the least uncertain item waiting evicts it; otherwise the offer is dropped;
* **deduplicated** by the link and ``prompt_id``: a prompt waiting or being asked is not queued
  twice (the offer counts as a duplicate);
* **prioritised** by the stand-in's uncertainty, ``1 - margin`` of the surrogate (top class
  probability minus the second), most uncertain first; without a surrogate every item has the
  same priority and the oldest goes first (the rule, and the backlog that keeps it, are
  :mod:`oracle_service.teacher_order`'s);
* **paced**: at most ``ORACLE_ASYNC_CALLS_PER_WINDOW`` asks start in any
  ``ORACLE_ASYNC_WINDOW_S`` seconds (unset: no pacing beyond the concurrency limit). The oracle
  cannot know how long the training runs are; whoever sets the budget sets the pace;
* **held while the budget is spent**: when the shared ledger has no call or dollar left, nothing
  is popped (the queue keeps its most uncertain items, evicting as usual) until ``PUT /budget``
  raises the limit; the ledger is read again every :data:`BUDGET_POLL_S` seconds.

What a crash loses: the items still waiting, at most the queue (they live in this process's
memory; with ``ORACLE_STORE`` the queue is shared in Redis instead and a crash loses only the
asks in flight: :mod:`oracle_service.redis_queue`). Never the ledger (every call is reserved
in it before it goes out and settled after, as for inline calls; a call in flight when the
process dies is counted as maybe billed), nor a line of the distillation log (each answer is
appended as it arrives).
"""

from __future__ import annotations

import asyncio
import itertools
import logging
import time
from collections import deque
from collections.abc import Awaitable, Callable
from dataclasses import dataclass, field
from typing import Any

from oracle_service.backends.base import Answer, Link, Query
from oracle_service.budget import BudgetState
from oracle_service.errors import StoreUnavailable
from oracle_service.metrics import Metrics
from oracle_service.prompts import prompt_id
from oracle_service.teacher_order import Backlog

log = logging.getLogger(__name__)

BUDGET_POLL_S = 1.0  # [s] between looks at a spent budget

Store = Callable[[str, Answer, str, str], None]
"""``(cache key, answer, link name, model)``: writes a teacher's answer to the answer cache."""


@dataclass(slots=True)
class _Item:
    key: str  # "<link>|<prompt_id under the link's model>"
    link: str
    query: Query
    uncertainty: float
    seq: int


@dataclass(slots=True)
class QueueCounts:
    """What happened to the offers and asks since the start (monotonic counters)."""

    queued: int = 0  # offers accepted
    duplicates: int = 0  # offers of a prompt already waiting or being asked
    dropped: int = 0  # offers refused because the queue was full of more uncertain items
    evicted: int = 0  # waiting items pushed out by a more uncertain offer
    asked: int = 0  # items sent to the LLM link
    answered: int = 0  # asks the LLM answered (written to the cache and the log)
    failed: dict[str, int] = field(default_factory=dict)  # asks that passed, by reason


class TeacherQueue:
    """A bounded, deduplicated, prioritised and paced queue of queries for the LLM links.

    :meth:`offer` is called on the event loop by the chain; :meth:`run` is the worker task
    (started by the service's lifespan, cancelled at shutdown).
    """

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
        budget: Callable[[], Awaitable[BudgetState]] | None = None,
    ) -> None:
        if capacity < 1:
            raise ValueError(f"the teacher queue needs room for at least 1 item, got {capacity}")
        if concurrency < 1:
            raise ValueError(f"concurrency must be at least 1, got {concurrency}")
        if calls_per_window is not None and calls_per_window < 1:
            raise ValueError(
                f"calls_per_window must be at least 1 or unset, got {calls_per_window}"
            )
        if window_s <= 0:
            raise ValueError(f"window_s must be positive, got {window_s}")
        self.links = links
        self.metrics = metrics
        self.store = store
        self.capacity = capacity
        self.concurrency = concurrency
        self.calls_per_window = calls_per_window
        self.window_s = window_s
        self.budget = budget  # the shared ledger's state; None: never held for the budget
        self.held_for_budget = False
        self.counts = QueueCounts()
        self._items: dict[str, _Item] = {}  # waiting, by key
        self._asking: set[str] = set()  # keys being asked
        self._order: Backlog[str] = Backlog(capacity)  # the waiting keys, in the asking order
        self._seq = itertools.count()
        self._starts: deque[float] = deque()  # monotonic start times of asks in the window
        self._wake = asyncio.Event()
        self._slots = asyncio.Semaphore(concurrency)
        self._tasks: set[asyncio.Task[Any]] = set()
        metrics.queue_depth.set_function(lambda: len(self._items))
        metrics.queue_calls_in_window.set_function(self.calls_in_window)

    # ------------------------------------------------------------------ offers

    @property
    def depth(self) -> int:
        return len(self._items)

    @property
    def in_flight(self) -> int:
        return len(self._asking)

    def offer(self, link: str, query: Query, uncertainty: float) -> str:
        """Queue ``query`` for ``link``; returns ``queued``, ``duplicate`` or ``dropped``.

        Never waits: called on a request's path."""
        model = self.links[link].model
        pid = query.prompt_id if model == query.teacher_model else prompt_id(model, query.prompt)
        key = f"{link}|{pid}"
        if key in self._items or key in self._asking:
            return self._count("duplicate")
        admitted, evicted = self._order.offer(key, uncertainty)
        if not admitted:
            return self._count("dropped")
        if evicted is not None:
            del self._items[evicted]
            self._count("evicted")
        self._items[key] = _Item(key, link, query, uncertainty, next(self._seq))
        self._wake.set()
        return self._count("queued")

    def _count(self, event: str) -> str:
        counts = self.counts
        if event == "duplicate":
            counts.duplicates += 1
        elif event == "dropped":
            counts.dropped += 1
        elif event == "evicted":
            counts.evicted += 1
        else:
            counts.queued += 1
        self.metrics.queue_events.labels(event).inc()
        return event

    def _pop(self) -> _Item | None:
        key = self._order.pop()
        return None if key is None else self._items.pop(key)

    # ------------------------------------------------------------------ pacing

    def calls_in_window(self) -> int:
        """Asks started in the last ``window_s`` seconds."""
        horizon = time.monotonic() - self.window_s
        while self._starts and self._starts[0] <= horizon:
            self._starts.popleft()
        return len(self._starts)

    def _pace_wait(self) -> float:
        """[s] until another ask may start (0: now)."""
        if self.calls_per_window is None or self.calls_in_window() < self.calls_per_window:
            return 0.0
        return max(self._starts[0] + self.window_s - time.monotonic(), 0.0)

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
                await self._slots.acquire()
                if await self._spent():
                    self._slots.release()
                    await asyncio.sleep(BUDGET_POLL_S)
                    continue
                item = self._pop()
                if item is None:
                    self._slots.release()
                    continue
                self._starts.append(time.monotonic())
                self._asking.add(item.key)
                task = asyncio.create_task(self._ask(item))
                self._tasks.add(task)
                task.add_done_callback(self._tasks.discard)
        finally:
            for task in list(self._tasks):
                task.cancel()
            if self._tasks:
                await asyncio.gather(*self._tasks, return_exceptions=True)

    async def _spent(self) -> bool:
        """Whether the shared budget has nothing left for another call (remembered for the
        view). A ledger that cannot be read holds nothing back: the link's own reservation
        decides, as for inline calls."""
        if self.budget is None:
            return False
        try:
            state = await self.budget()
        except StoreUnavailable:  # away or refusing: said once by the store, not every look
            self.held_for_budget = False
            return False
        except Exception:
            log.exception("the teacher queue could not read the budget ledger")
            self.held_for_budget = False
            return False
        left_usd, left_calls = state.remaining_usd, state.remaining_calls
        # Asks this queue started whose reservation the ledger does not show yet would take
        # calls the ledger still counts as left: start no more than what remains after them.
        unreserved = max(len(self._asking) - state.reserved_calls, 0)
        self.held_for_budget = (left_calls is not None and left_calls <= unreserved) or (
            left_usd is not None and left_usd <= 0.0
        )
        return self.held_for_budget

    async def _ask(self, item: _Item) -> str:
        """Ask ``item``; its outcome: ``answered``, the reason the link passed, or ``error``."""
        link = self.links[item.link]
        outcome = "error"
        try:
            self.counts.asked += 1
            result = await link.answer(item.query)
            outcome = "answered" if isinstance(result, Answer) else result.reason
            if isinstance(result, Answer):
                self.counts.answered += 1
                self.metrics.queue_asks.labels("answered").inc()
                if self.store is not None:
                    key = item.key.split("|", 1)[1]
                    self.store(key, result, item.link, link.model)
            else:
                failed = self.counts.failed
                failed[result.reason] = failed.get(result.reason, 0) + 1
                self.metrics.queue_asks.labels(result.reason).inc()
                if result.reason not in ("budget",):
                    log.info(
                        "queued ask of %s for %s passed: %s %s",
                        item.link, item.query.prompt_id, result.reason, result.detail,
                    )  # fmt: skip
        except Exception:  # the worker must outlive any one ask
            log.exception("queued ask of %s for %s failed", item.link, item.query.prompt_id)
            self.counts.failed["error"] = self.counts.failed.get("error", 0) + 1
            self.metrics.queue_asks.labels("error").inc()
        finally:
            self._asking.discard(item.key)
            self._slots.release()
        return outcome

    async def drained(self, timeout: float | None = None) -> bool:
        """Wait until nothing waits and nothing is being asked (tests, shutdown); returns
        whether that happened within ``timeout`` seconds."""
        deadline = None if timeout is None else time.monotonic() + timeout
        while self._items or self._asking:
            if deadline is not None and time.monotonic() >= deadline:
                return False
            await asyncio.sleep(0.01)
        return True

    async def aclose(self) -> None:
        """Release what the queue holds (a shared queue: its Redis connections)."""

    def view(self) -> dict[str, Any]:
        """The queue's state for ``GET /budget``."""
        c = self.counts
        return {
            "held_for_budget": self.held_for_budget,
            "depth": self.depth,
            "capacity": self.capacity,
            "in_flight": self.in_flight,
            "queued": c.queued,
            "duplicates": c.duplicates,
            "dropped": c.dropped,
            "evicted": c.evicted,
            "asked": c.asked,
            "answered": c.answered,
            "failed": dict(c.failed),
            "calls_in_window": self.calls_in_window(),
            "calls_per_window": self.calls_per_window,
            "window_s": self.window_s,
        }
