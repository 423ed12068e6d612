"""The rate history behind the dashboard's charts (``GET /stats/history``): the counters the
service keeps anyway, sampled every ``ORACLE_HISTORY_EVERY_S`` seconds by one task beside the
service, the last :data:`KEEP` samples kept (an hour at the default of 10 s).

A sample reads the answers by source and the cache's lookups from this process's Prometheus
registry, the budget's totals from its ledger (with ``ORACLE_STORE``, the store's, shared by
every replica) and the teacher queue's depth and drops from its view. Nothing runs per request:
a page opened late still draws the last hour, from one read. Each replica keeps its own
history, as it keeps its own counters; the route names the replica that answered.
"""

from __future__ import annotations

import asyncio
import logging
import time
from collections import deque
from collections.abc import Awaitable, Callable

from oracle_service.budget import BudgetState
from oracle_service.contract.dashboard import HistorySample
from oracle_service.metrics import Metrics
from oracle_service.teacher import QueueView

log = logging.getLogger(__name__)

KEEP = 360  # samples: one hour at one every 10 s


class RateHistory:
    """A ring of the last ``keep`` :class:`HistorySample`; :meth:`run` adds one every
    ``every_s`` seconds, the first at once."""

    def __init__(
        self,
        metrics: Metrics,
        every_s: float,
        *,
        budget: Callable[[], Awaitable[BudgetState]] | None,
        queue: Callable[[], QueueView],
        keep: int = KEEP,
        clock: Callable[[], float] = time.time,
    ) -> None:
        if not every_s > 0:
            raise ValueError(f"the history's interval must be over 0 s, not {every_s!r}")
        if keep < 2:
            raise ValueError(f"the history must keep at least 2 samples, not {keep!r}")
        self.metrics = metrics
        self.every_s = every_s
        self.keep = keep
        self._budget = budget
        self._queue = queue
        self._clock = clock
        self._samples: deque[HistorySample] = deque(maxlen=keep)
        self._budget_failing = False

    @property
    def samples(self) -> list[HistorySample]:
        """The samples kept, oldest first."""
        return list(self._samples)

    async def sample(self) -> HistorySample:
        """Read the counters now and keep them (the oldest sample goes once ``keep`` are
        kept)."""
        answers: dict[str, int] = {}
        fallback = 0
        for family in self.metrics.answers.collect():
            for s in family.samples:
                if not s.name.endswith("_total"):
                    continue
                source = s.labels["source"]
                answers[source] = answers.get(source, 0) + int(s.value)
                if s.labels["fallback"] == "true":
                    fallback += int(s.value)
        deferred = sum(
            int(s.value)
            for family in self.metrics.deferred.collect()
            for s in family.samples
            if s.name.endswith("_total")
        )
        lookups = {
            s.labels["result"]: int(s.value)
            for family in self.metrics.cache_lookups.collect()
            for s in family.samples
            if s.name.endswith("_total")
        }
        state = await self._budget_state()
        queue = self._queue()
        taken = HistorySample(
            t=self._clock(),
            answers=dict(sorted(answers.items())),
            fallback=fallback,
            deferred=deferred,
            cache_hits=lookups.get("hit", 0),
            cache_misses=lookups.get("miss", 0),
            llm_calls=state.calls if state is not None else None,
            spent_usd=state.spent_usd if state is not None else None,
            refused=state.refused if state is not None else None,
            queue_depth=queue["depth"],
            queue_dropped=queue["dropped"],
        )
        self._samples.append(taken)
        return taken

    async def _budget_state(self) -> BudgetState | None:
        """The ledger's state, or None when there is none or it does not answer (a store
        away): the sample says so with nulls, and the next one tries again."""
        if self._budget is None:
            return None
        try:
            state = await self._budget()
        except Exception as exc:  # the store away, a broken ledger: the history goes on
            if not self._budget_failing:
                log.warning("the rate history reads no budget: %s", exc)
            self._budget_failing = True
            return None
        self._budget_failing = False
        return state

    async def run(self) -> None:
        """Sample now, then every ``every_s`` seconds, until cancelled."""
        while True:
            try:
                await self.sample()
            except Exception:  # a history that stops would say nothing of why
                log.exception("the rate history could not take a sample")
            await asyncio.sleep(self.every_s)
