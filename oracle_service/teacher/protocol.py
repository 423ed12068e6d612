"""The asynchronous teacher's queue: its protocol, and the values both queues return.

In the chain's ``async`` mode a request that reaches an LLM link is answered at once by a
stand-in and its query is offered to the queue (:meth:`TeacherQueue.offer`, on the request's
path: it never waits); the queue's worker (:meth:`TeacherQueue.run`) asks the LLM link in the
background and writes every answer to the answer cache. Two implementations, each used
through this protocol alone:

* :class:`~oracle_service.teacher.embedded.LocalTeacherQueue`, in this process's memory: no
  I/O at all (its offer's outcome is known at once);
* :class:`~oracle_service.teacher.redis.SharedTeacherQueue`, in the shared store
  (``ORACLE_STORE``), one queue for every replica: every command awaited on the store's
  asyncio client (its offer's outcome is known once Redis ran the offer's script).

The rules, the same for both: bounded (a full queue evicts its least uncertain item for a
strictly more uncertain offer, otherwise drops the offer), deduplicated by link and prompt id
(waiting or being asked), most uncertain first (then oldest), paced, and held while the shared
budget is spent (:mod:`oracle_service.teacher.order` holds the order).
"""

from __future__ import annotations

import asyncio
from collections.abc import Awaitable, Callable
from typing import Literal, Protocol, TypedDict

from oracle_service.budget import BudgetState
from oracle_service.links.base import Answer, Query

#: What became of an offer: ``queued`` (waiting now; it may have evicted a less uncertain item),
#: ``duplicate`` (its prompt waits or is being asked already) or ``dropped`` (the queue is full
#: of items at least as uncertain, or, shared, its offers cannot reach Redis).
Outcome = Literal["queued", "duplicate", "dropped"]
OUTCOMES: tuple[Outcome, ...] = ("queued", "duplicate", "dropped")

Store = Callable[[str, Answer, str, str], None]
"""``(cache key, answer, link name, model)``: writes a teacher's answer to the answer cache."""

BudgetReader = Callable[[], Awaitable[BudgetState]]
"""The shared ledger's state, read before each ask (the queue holds while it is spent)."""


class QueueView(TypedDict):
    """The queue for ``GET /budget`` (counters since the start; shared: every replica's)."""

    held_for_budget: bool
    depth: int
    capacity: int
    in_flight: int
    queued: int
    duplicates: int
    dropped: int
    evicted: int
    asked: int
    answered: int
    failed: dict[str, int]
    calls_in_window: int
    calls_per_window: int | None
    window_s: float


class TeacherQueue(Protocol):
    """A bounded, deduplicated, prioritised and paced queue of queries for the LLM links."""

    @property
    def depth(self) -> int:
        """Items waiting (shared: as of the last look at Redis)."""
        ...

    @property
    def in_flight(self) -> int:
        """Items being asked (shared: by every replica, as of the last look)."""
        ...

    def offer(self, link: str, query: Query, uncertainty: float) -> asyncio.Future[Outcome]:
        """Offer ``query`` for ``link``; never waits (a request's path). The future's result is
        the :data:`Outcome`; whoever needs it awaits it, the chain does not."""
        ...

    async def run(self) -> None:
        """The worker: ask what waits, forever (until cancelled)."""
        ...

    async def drained(self, timeout: float | None = None) -> bool:
        """Wait until nothing waits and nothing is being asked; whether that happened within
        ``timeout`` seconds."""
        ...

    def view(self) -> QueueView:
        """The queue's state for ``GET /budget`` (no I/O)."""
        ...

    async def aclose(self) -> None:
        """Release what the queue holds."""
        ...
