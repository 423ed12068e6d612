"""The asynchronous teacher's queue shared by replicas (``ORACLE_STORE=redis://...``).

:class:`SharedTeacherQueue` satisfies :class:`~oracle_service.teacher.protocol.TeacherQueue`
with the rules of the embedded queue and its waiting items, its in-flight set, its pacing and
its counters in Redis, so that any number of replicas ask no more and no faster than one (every
command awaited on the store's asyncio client; the asking itself is the same
:class:`~oracle_service.teacher.asking.Asker` as the embedded queue's):

* ``oracle:{tq}:prio``, a sorted set: one member per waiting item, scored by its uncertainty;
  the member is ``<15 digits>|<link>|<prompt_id>``, the digits falling as items arrive, so that
  among equal scores ``ZPOPMAX`` takes the oldest and the lowest rank is the newest (the same
  order as the embedded queue: most uncertain first, then oldest; evict the least uncertain,
  then newest);
* ``oracle:{tq}:items``, a hash: ``<link>|<prompt_id>`` → what it takes to ask (the link, the
  observation, the teacher model and the surrogate threshold, as JSON): deduplication by
  ``prompt_id`` is a look-up in it and in ``oracle:{tq}:asking``;
* ``oracle:{tq}:asking``, a sorted set of the items being asked, scored by when their ask
  expires (``ask_ttl_s``; a replica killed mid-ask leaves its entries there no longer);
* ``oracle:{tq}:starts``, a sorted set of ask start times [ms, Redis's clock]: the pacing window
  (at most ``calls_per_window`` asks start in any ``window_s``), shared by every replica;
* ``oracle:{tq}:counts``, a hash: the queue's counters (queued, ..., ``failed:<reason>``).

Offering and popping are Lua scripts, in :mod:`oracle_service.teacher.redis_scripts` (atomic;
one clock, Redis's ``TIME``): an offer dedups, makes room by evicting or drops, and queues in
one step; a pop checks the window, takes the most uncertain item, marks it being asked and
counts the start in one step, so two replicas never take the same item or pass the pace
between them. This module holds the queue that runs them: the outbox and its sender, the
worker that pops and asks, and the view.

:meth:`~SharedTeacherQueue.offer` is called on a request's path and never waits: the offer goes
to a local outbox that a task sends to Redis at once (many offers a round trip); its future
gets the offer script's outcome (``queued``, ``duplicate`` or ``dropped``, as the embedded
queue's), or ``dropped`` when the offer cannot reach Redis. Each replica's worker pops
while it has a free concurrency slot (``ORACLE_LLM_CONCURRENCY`` is per replica; the pace and
the budget are shared). ``GET /budget`` and ``/metrics`` show the shared queue (depth, in
flight, calls in the window, counters), refreshed every :data:`POLL_S`.

What a crash of a replica loses: the items it had popped and was asking (its in-flight entries
expire and their prompts are queued again when a trainer next sends them) and the offers in its
outbox not yet sent (milliseconds' worth). The waiting items stay in Redis for the other
replicas. Redis itself keeps them as it keeps everything (the append-only file).

The queue talks to Redis through the replica's :class:`~oracle_service.store.connection.RedisStore`
(its asyncio client, :meth:`~oracle_service.store.connection.RedisStore.arun`): the same options and
the same breaker as the cache, the ledger and the label jobs.
"""

from __future__ import annotations

import asyncio
import functools
import json
import logging
from collections.abc import Awaitable, Callable
from dataclasses import dataclass
from typing import TypedDict

from oracle_service.contract.schemas import Observation
from oracle_service.errors import StoreUnavailable
from oracle_service.links.base import Link, Query
from oracle_service.metrics import Metrics
from oracle_service.store.connection import Client, RedisStore, honour_cancel, key
from oracle_service.teacher.asking import Asker, Item, QueueOptions
from oracle_service.teacher.protocol import OUTCOMES, BudgetReader, Outcome, QueueView, Store
from oracle_service.teacher.redis_scripts import OFFER, POP, STATS

log = logging.getLogger(__name__)

POLL_S = 0.2  # [s] between looks at an empty shared queue, and between refreshes of the view
OUTBOX_LIMIT = 10_000  # offers kept unsent (Redis slow or unreachable) before more are dropped


class SharedTeacherQueue:
    """The teacher queue in Redis, shared by every replica on it."""

    def __init__(
        self,
        links: dict[str, Link],
        metrics: Metrics,
        store: Store | None,
        *,
        redis_store: RedisStore,
        ask_ttl_s: float = 300.0,
        capacity: int = 10_000,
        concurrency: int = 8,
        calls_per_window: int | None = None,
        window_s: float = 60.0,
        budget: BudgetReader | None = None,
    ) -> None:
        if ask_ttl_s <= 0:
            raise ValueError(f"ask_ttl_s must be positive, got {ask_ttl_s}")
        self.options = QueueOptions(capacity, concurrency, calls_per_window, window_s)
        self.links = links
        self.metrics = metrics
        self.asker = Asker(links, metrics, store, concurrency, budget)
        self.redis_store = redis_store
        self.ask_ttl_s = ask_ttl_s
        names = ("prio", "items", "asking", "seq", "counts", "starts", "startseq")
        # One hash tag: a script's keys must share a slot on a Redis Cluster.
        self.keys = {name: key("{tq}", name) for name in names}
        self._offer_script = redis_store.script(OFFER)
        self._pop_script = redis_store.script(POP)
        self._stats_script = redis_store.script(STATS)
        self._outbox: list[_Offer] = []  # offers to send
        self._in_transit = 0  # offers taken from the outbox whose script has not answered
        self._sent = asyncio.Event()
        self._wake = asyncio.Event()
        self._shared = SharedState(depth=0, in_flight=0, calls=0, counts={})
        self._unreachable = False
        self._ending: set[asyncio.Future[None]] = set()  # ends of asks being written
        metrics.queue_depth.set_function(lambda: self._shared["depth"])
        metrics.queue_calls_in_window.set_function(lambda: self._shared["calls"])

    # ------------------------------------------------------------------ offers

    @property
    def depth(self) -> int:
        return self._shared["depth"]

    @property
    def in_flight(self) -> int:
        return self._shared["in_flight"]

    def calls_in_window(self) -> int:
        return self._shared["calls"]

    def offer(self, link: str, query: Query, uncertainty: float) -> asyncio.Future[Outcome]:
        """Send ``query`` for ``link`` to the shared queue; never waits. The future gets what
        the shared script decided (``queued``, ``duplicate`` or ``dropped``), or ``dropped`` at
        once when the local outbox already holds :data:`OUTBOX_LIMIT` unsent offers (Redis too
        slow or unreachable), or when the offer could not be sent."""
        outcome: asyncio.Future[Outcome] = asyncio.get_running_loop().create_future()
        if len(self._outbox) >= OUTBOX_LIMIT:
            self.metrics.queue_events.labels("dropped").inc()
            outcome.set_result("dropped")
            return outcome
        payload = {
            "link": link,
            "observation": query.observation.model_dump_json(),
            "teacher_model": query.teacher_model,
            "min_confidence": query.surrogate_min_confidence,
        }
        self._outbox.append(
            _Offer(self.asker.key_of(link, query), uncertainty, json.dumps(payload), outcome)
        )
        self._sent.set()  # the sender
        self._wake.set()  # the worker, if it waits for an item
        return outcome

    async def _send(self) -> None:
        """Send the outbox, many offers to a round trip."""
        batch, self._outbox = self._outbox, []
        if not batch:
            return
        keys = [self.keys[n] for n in ("prio", "items", "asking", "seq", "counts")]
        self._in_transit = len(batch)

        async def send(client: Client) -> list[str]:
            async with client.pipeline(transaction=False) as pipe:
                for offer in batch:
                    args: list[str | float] = [
                        offer.key, offer.uncertainty, offer.payload, self.options.capacity
                    ]  # fmt: skip
                    await self._offer_script(keys=keys, args=args, client=pipe)
                replies: list[str] = await pipe.execute()
                return replies

        try:
            outcomes = await self.redis_store.arun("queueing for the teacher", send)
        except BaseException:
            for offer in batch:  # not sent: dropped (the chain sends the prompt again later)
                if not offer.outcome.done():
                    offer.outcome.set_result("dropped")
            raise
        finally:
            self._in_transit = 0
        for offer, reply in zip(batch, outcomes, strict=True):
            if reply == "evicted":
                self.metrics.queue_events.labels("evicted").inc()
            outcome: Outcome = "queued" if reply in ("queued", "evicted") else _outcome(reply)
            self.metrics.queue_events.labels(outcome).inc()
            if not offer.outcome.done():
                offer.outcome.set_result(outcome)

    # ------------------------------------------------------------------ worker

    async def run(self) -> None:
        """Send offers, keep the view fresh, and ask what the shared queue gives, while this
        replica has a concurrency slot free (until cancelled)."""
        helpers = [
            asyncio.create_task(self._forever(self._send, "sending offers")),
            asyncio.create_task(self._forever(self.refresh, "reading the queue", POLL_S)),
        ]
        try:
            await self._work()
        finally:
            for task in helpers:
                task.cancel()
            await asyncio.gather(*helpers, return_exceptions=True)
            await self.asker.stop()
            for offer in self._outbox:
                if not offer.outcome.done():
                    offer.outcome.set_result("dropped")

    async def _forever(
        self, step: Callable[[], Awaitable[object]], what: str, every: float | None = None
    ) -> None:
        while True:
            honour_cancel()
            if every is None:  # the sender: as soon as something is offered
                if not self._outbox:
                    self._sent.clear()
                    await self._sent.wait()
            try:
                await step()
            except _errors() as exc:
                self._say_unreachable(what, exc)
                await asyncio.sleep(POLL_S)
            else:
                self._unreachable = False
            if every is not None:
                await asyncio.sleep(every)

    def _say_unreachable(self, what: str, exc: Exception) -> None:
        if not self._unreachable and not isinstance(exc, StoreUnavailable):  # (said by the store)
            log.error("teacher queue: Redis does not answer %s (retrying): %s", what, exc)
            self._unreachable = True

    async def _work(self) -> None:
        pace = self.options.calls_per_window or 0
        window_ms = int(self.options.window_s * 1000)
        keys = [self.keys[n] for n in ("prio", "items", "asking", "starts", "counts", "startseq")]
        args = [pace, window_ms, int(self.ask_ttl_s * 1000)]
        while True:
            honour_cancel()
            if not await self.asker.slot():
                continue
            try:
                reply: list[str] = await self.redis_store.arun(
                    "a pop", lambda c: self._pop_script(keys=keys, args=args, client=c)
                )
            except _errors() as exc:
                self.asker.slots.release()
                self._say_unreachable("a pop", exc)
                await asyncio.sleep(POLL_S)
                continue
            if reply[0] != "item":
                self.asker.slots.release()
                if reply[0] == "wait":  # the window's asks have started: until one leaves it
                    await asyncio.sleep(max(float(reply[1]) / 1000, 0.001))
                else:  # nothing waits: look again soon, or as soon as this replica offers
                    self._wake.clear()
                    try:  # not wait_for: on 3.11 it can turn the shutdown's cancel into a timeout
                        async with asyncio.timeout(POLL_S):
                            await self._wake.wait()
                    except TimeoutError:
                        pass
                    await asyncio.sleep(0)  # let the sender send what woke us
                continue
            item = self._item(reply[1], reply[2])
            if item is None:
                self.asker.slots.release()
                continue
            asking = self.asker.start(item)
            asking.add_done_callback(functools.partial(self._ended, item))

    def _item(self, item_key: str, raw: str | None) -> Item | None:
        try:
            payload = json.loads(raw or "")
            observation = Observation.model_validate_json(payload["observation"])
            query = Query.of(observation, payload["teacher_model"], payload["min_confidence"])
            if payload["link"] not in self.links:
                raise KeyError(payload["link"])
        except Exception as exc:  # another version's item, or a corrupt one: never asked
            log.error("teacher queue: skipping an item it cannot read (%s): %s", item_key, exc)
            return None
        return Item(item_key, payload["link"], query, 0.0, 0)

    def _ended(self, item: Item, asking: asyncio.Task[str]) -> None:
        """An ask ended here: take it out of the shared in-flight set and count it there."""
        if asking.cancelled():
            return  # shutting down: its in-flight entry expires by itself
        outcome = asking.result()
        field = "answered" if outcome == "answered" else f"failed:{outcome}"
        ending = asyncio.ensure_future(self._end(item, field))
        self._ending.add(ending)
        ending.add_done_callback(self._ending.discard)

    async def _end(self, item: Item, field: str) -> None:
        async def end(client: Client) -> None:
            async with client.pipeline(transaction=False) as pipe:
                pipe.zrem(self.keys["asking"], item.key)
                pipe.hincrby(self.keys["counts"], field, 1)
                await pipe.execute()

        try:
            await self.redis_store.arun("the end of an ask", end)
        except _errors() as exc:  # its in-flight entry expires by itself
            self._say_unreachable("the end of an ask", exc)

    # ------------------------------------------------------------------ view

    async def refresh(self) -> SharedState:
        """Read the shared queue's depth, in-flight count, window and counters."""
        keys = [self.keys[n] for n in ("items", "asking", "starts", "counts")]
        window = int(self.options.window_s * 1000)
        depth, asking, calls, flat = await self.redis_store.arun(
            "reading the teacher's queue",
            lambda c: self._stats_script(keys=keys, args=[window], client=c),
        )
        counts = {str(flat[i]): int(flat[i + 1]) for i in range(0, len(flat), 2)}
        self._shared = SharedState(
            depth=int(depth), in_flight=int(asking), calls=int(calls), counts=counts
        )
        return self._shared

    async def drained(self, timeout: float | None = None) -> bool:
        """Wait until nothing waits or is being asked in the shared queue, nor is being sent
        or asked here."""
        loop = asyncio.get_running_loop()
        deadline = None if timeout is None else loop.time() + timeout
        while True:
            shared = await self.refresh()
            here = self._outbox or self._in_transit or self.asker.asking or self._ending
            if not (here or shared["depth"] or shared["in_flight"]):
                return True
            if deadline is not None and loop.time() >= deadline:
                return False
            await asyncio.sleep(0.02)

    def view(self) -> QueueView:
        """The shared queue for ``GET /budget`` (as of the last refresh, at most
        :data:`POLL_S` old): every replica shows the same numbers."""
        counts = self._shared["counts"]
        failed = {
            name.split(":", 1)[1]: n for name, n in counts.items() if name.startswith("failed:")
        }
        return QueueView(
            held_for_budget=self.asker.held_for_budget,
            depth=self.depth,
            capacity=self.options.capacity,
            in_flight=self.in_flight,
            queued=counts.get("queued", 0),
            duplicates=counts.get("duplicates", 0),
            dropped=counts.get("dropped", 0),
            evicted=counts.get("evicted", 0),
            asked=counts.get("asked", 0),
            answered=counts.get("answered", 0),
            failed=failed,
            calls_in_window=self.calls_in_window(),
            calls_per_window=self.options.calls_per_window,
            window_s=self.options.window_s,
        )

    async def aclose(self) -> None:
        """The ends of asks still being written; the connection is the replica's store's."""
        if self._ending:
            await asyncio.gather(*self._ending, return_exceptions=True)


@dataclass(slots=True)
class _Offer:
    key: str
    uncertainty: float
    payload: str
    outcome: asyncio.Future[Outcome]


class SharedState(TypedDict):
    """The shared queue as last read: waiting, being asked, asks started in the window, and
    the counters (``queued``, ..., ``failed:<reason>``)."""

    depth: int
    in_flight: int
    calls: int
    counts: dict[str, int]


def _outcome(reply: str) -> Outcome:
    if reply in OUTCOMES:
        return reply  # narrowed to Outcome by the membership test
    raise ValueError(f"the offer script answered {reply!r}")


def _errors() -> tuple[type[Exception], ...]:
    import redis

    return (StoreUnavailable, redis.RedisError, OSError)
