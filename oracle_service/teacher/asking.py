"""What both teacher queues do once an item is taken: ask its LLM link, within this process's
concurrency slots, hold while the shared budget is spent, write the answer to the cache, count.

Each queue composes one :class:`Asker`; the queues differ in where items wait (memory, or the
shared store) and how the pace is kept, not in how an item is asked.
"""

from __future__ import annotations

import asyncio
import logging
from dataclasses import dataclass, field

from oracle_service.domain.prompts import prompt_id
from oracle_service.errors import StoreUnavailable
from oracle_service.links.base import Answer, Link, Query
from oracle_service.metrics import Metrics
from oracle_service.teacher.protocol import BudgetReader, Store

log = logging.getLogger(__name__)

BUDGET_POLL_S = 1.0  # [s] between looks at a spent budget


@dataclass(frozen=True, slots=True)
class QueueOptions:
    """A queue's bounds, checked when it is made."""

    capacity: int = 10_000  # items waiting, at most
    concurrency: int = 8  # asks in flight in this process, at most
    calls_per_window: int | None = None  # asks started per window, at most (None: no pace)
    window_s: float = 60.0  # [s] the pacing window

    def __post_init__(self) -> None:
        if self.capacity < 1:
            raise ValueError(
                f"the teacher queue needs room for at least 1 item, got {self.capacity}"
            )
        if self.concurrency < 1:
            raise ValueError(f"concurrency must be at least 1, got {self.concurrency}")
        if self.calls_per_window is not None and self.calls_per_window < 1:
            raise ValueError(
                f"calls_per_window must be at least 1 or unset, got {self.calls_per_window}"
            )
        if self.window_s <= 0:
            raise ValueError(f"window_s must be positive, got {self.window_s}")


@dataclass(slots=True)
class Item:
    key: str  # "<link>|<prompt_id under the link's model>"
    link: str
    query: Query
    uncertainty: float
    seq: int


@dataclass(slots=True)
class AskCounts:
    """What happened to the asks of this process since the start (monotonic counters)."""

    asked: int = 0  # items sent to the LLM link
    answered: int = 0  # asks the LLM answered (written to the cache and the log)
    failed: dict[str, int] = field(default_factory=dict)  # asks that passed, by reason


class Asker:
    """Asks items of one queue, at most ``concurrency`` at once."""

    def __init__(
        self,
        links: dict[str, Link],
        metrics: Metrics,
        store: Store | None,
        concurrency: int,
        budget: BudgetReader | None,
    ) -> None:
        self.links = links
        self.metrics = metrics
        self.store = store
        self.budget = budget  # the shared ledger's state; None: never held for the budget
        self.held_for_budget = False
        self.counts = AskCounts()
        self.asking: set[str] = set()  # keys being asked here
        self.slots = asyncio.Semaphore(concurrency)
        self._tasks: set[asyncio.Task[str]] = set()

    def key_of(self, link: str, query: Query) -> str:
        """``<link>|<prompt_id>`` under the link's own model (the cache key of its answer)."""
        model = self.links[link].model
        pid = query.prompt_id if model == query.teacher_model else prompt_id(model, query.prompt)
        return f"{link}|{pid}"

    async def slot(self) -> bool:
        """Take a concurrency slot; False (no slot held, after a pause) while the budget is
        spent: the caller looks again."""
        await self.slots.acquire()
        if await self.spent():
            self.slots.release()
            await asyncio.sleep(BUDGET_POLL_S)
            return False
        return True

    async def spent(self) -> bool:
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
        # Asks started here whose reservation the ledger does not show yet would take calls
        # the ledger still counts as left: start no more than what remains after them.
        unreserved = max(len(self.asking) - state.reserved_calls, 0)
        self.held_for_budget = (left_calls is not None and left_calls <= unreserved) or (
            left_usd is not None and left_usd <= 0.0
        )
        return self.held_for_budget

    def start(self, item: Item) -> asyncio.Task[str]:
        """Ask ``item`` in a task of its own, in the slot :meth:`slot` took (given back when
        the ask ends); the task's result is the ask's outcome."""
        self.asking.add(item.key)
        task = asyncio.create_task(self._ask(item))
        self._tasks.add(task)
        task.add_done_callback(self._tasks.discard)
        return task

    async def _ask(self, item: Item) -> str:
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
                    self.store(item.key.split("|", 1)[1], result, item.link, link.model)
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
            self.asking.discard(item.key)
            self.slots.release()
        return outcome

    async def stop(self) -> None:
        """Cancel the asks in flight (shutdown: each settles as maybe billed) and wait."""
        tasks = list(self._tasks)
        for task in tasks:
            task.cancel()
        if tasks:
            await asyncio.gather(*tasks, return_exceptions=True)
