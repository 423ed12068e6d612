"""The asynchronous teacher's order: which waiting prompt is asked next, and which one a full
queue gives up for a new offer.

* **asked first**: the most uncertain, then the oldest (the first offered);
* **given up first** when the queue is full: the least uncertain, then the newest;
* an offer to a full queue **gets in** only when it is strictly more uncertain than the least
  uncertain item waiting, which it then evicts; otherwise it is dropped.

:class:`Backlog` keeps the waiting keys in that order. It is pure: no I/O, no clock, no event
loop, no counters; it knows keys and their uncertainty only. The embedded queue
(:class:`oracle_service.teacher.embedded.LocalTeacherQueue`) orders its items with it, and so
does the offline simulation of the benchmark (``benchmarks.async_teacher.what_if``). The queue
shared in Redis (:mod:`oracle_service.teacher.redis`) keeps the same order in a sorted set.
"""

from __future__ import annotations

import heapq
import itertools
from collections.abc import Hashable
from typing import Generic, TypeVar

K = TypeVar("K", bound=Hashable)


def ask_rank(uncertainty: float, seq: int) -> tuple[float, int]:
    """The smallest is asked first: the most uncertain, then the oldest (``seq`` grows as items
    are offered)."""
    return (-uncertainty, seq)


def evict_rank(uncertainty: float, seq: int) -> tuple[float, int]:
    """The smallest is given up first: the least uncertain, then the newest."""
    return (uncertainty, -seq)


def displaces(offer: float, worst: float) -> bool:
    """Whether an offer of uncertainty ``offer`` to a full queue evicts its least uncertain item
    (of uncertainty ``worst``): only when strictly more uncertain."""
    return offer > worst


class Backlog(Generic[K]):
    """At most ``capacity`` waiting keys in the order of the module's rule.

    Two heaps, one per direction, with lazy deletion: an entry whose key was asked or evicted
    since is dropped when it comes to the top, and a heap holding many more dead entries than
    live ones is rebuilt."""

    def __init__(self, capacity: int) -> None:
        if capacity < 1:
            raise ValueError(f"the backlog needs room for at least 1 item, got {capacity}")
        self.capacity = capacity
        self._waiting: dict[K, tuple[float, int]] = {}  # key -> (uncertainty, seq)
        self._first: list[tuple[float, int, K]] = []  # ask_rank order
        self._last: list[tuple[float, int, K]] = []  # evict_rank order
        self._seq = itertools.count()

    def __len__(self) -> int:
        return len(self._waiting)

    def __contains__(self, key: object) -> bool:
        return key in self._waiting

    def offer(self, key: K, uncertainty: float) -> tuple[bool, K | None]:
        """Place ``key`` (not waiting already: ``ValueError``); returns whether it got in, and
        the key it evicted to get in (``None``: none)."""
        if key in self._waiting:
            raise ValueError(f"{key!r} is waiting already: a duplicate is the caller's to count")
        evicted: K | None = None
        if len(self._waiting) >= self.capacity:
            worst = self._least()
            if not displaces(uncertainty, self._waiting[worst][0]):
                return False, None
            del self._waiting[worst]
            evicted = worst
        seq = next(self._seq)
        self._waiting[key] = (uncertainty, seq)
        heapq.heappush(self._first, (*ask_rank(uncertainty, seq), key))
        heapq.heappush(self._last, (*evict_rank(uncertainty, seq), key))
        self._compact()
        return True, evicted

    def pop(self) -> K | None:
        """Take the key to ask next out of the backlog (``None``: nothing waits)."""
        while self._first:
            _, seq, key = heapq.heappop(self._first)
            if self._alive(key, seq):
                del self._waiting[key]
                return key
        return None

    def _least(self) -> K:
        """The key a full backlog gives up first (the backlog is not empty)."""
        while not self._alive(self._last[0][2], -self._last[0][1]):
            heapq.heappop(self._last)
        return self._last[0][2]

    def _alive(self, key: K, seq: int) -> bool:
        held = self._waiting.get(key)
        return held is not None and held[1] == seq

    def _compact(self) -> None:
        """Rebuild a heap that holds many more dead entries than live ones."""
        if len(self._first) > 4 * len(self._waiting) + 64:
            self._first = [e for e in self._first if self._alive(e[2], e[1])]
            heapq.heapify(self._first)
        if len(self._last) > 4 * len(self._waiting) + 64:
            self._last = [e for e in self._last if self._alive(e[2], -e[1])]
            heapq.heapify(self._last)
