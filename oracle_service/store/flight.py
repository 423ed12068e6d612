"""Single-flight across replicas: one LLM call for one prompt, whichever replica is asked.

Within a process the LLM link already shares one call among identical prompts in flight. With
``ORACLE_STORE`` the first replica to ask also takes a lock in Redis (``flight:<model|prompt>``,
``SET NX PX``, ``ORACLE_FLIGHT_LOCK_S``) which the owner renews every third of its life while it
asks, however long the LLM takes; a replica that finds the lock taken waits, polling every
:data:`POLL_S`, for the owner's result (kept :data:`RESULT_TTL_S` under ``flight:<...>:result``,
a pass included, exactly what a joiner in the same process would get). Only when the lock is
gone without a result (its owner was killed, or cut off from Redis) does a waiter take the lock
and ask itself.

With Redis unreachable (or refusing writes: full memory, a read-only replica) a replica asks
alone: the budget ledger, which fails closed, decides whether the call may go out, so the worst
case is one call per replica, never a spend unrecorded. A lock that cannot be given back after
the call never costs its answer: the answer is returned all the same, and the give-back (with
the result for the waiters) waits in a :class:`~oracle_service.store.backlog.Backlog` until
Redis takes it; meanwhile the lock, no longer renewed, holds the waiters off the prompt until it
expires, so that the prompt is not paid twice while its answer waits to be written.
"""

from __future__ import annotations

import asyncio
import json
import logging
import secrets
from collections.abc import Awaitable, Callable
from typing import Any

from oracle_service.contract.schemas import Action
from oracle_service.errors import StoreUnavailable
from oracle_service.links.base import Answer, Pass
from oracle_service.store.backlog import Backlog
from oracle_service.store.connection import Client, RedisStore, honour_cancel, key

log = logging.getLogger(__name__)

POLL_S = 0.05  # [s] between two looks of a waiting replica
RESULT_TTL_S = 30.0  # [s] an owner's result is kept for its waiters

# KEYS: lock, result. ARGV: token, lock ms. Returns the result, or 1 (the lock is ours), or 0.
_TAKE = """
local done = redis.call('GET', KEYS[2])
if done then return done end
if redis.call('SET', KEYS[1], ARGV[1], 'NX', 'PX', ARGV[2]) then return 1 end
return 0
"""

# KEYS: lock. ARGV: token, lock ms.
_RENEW = """
if redis.call('GET', KEYS[1]) == ARGV[1] then return redis.call('PEXPIRE', KEYS[1], ARGV[2]) end
return 0
"""

# KEYS: lock, result. ARGV: token, result ('' = none), result ms.
_GIVE_BACK = """
if ARGV[2] ~= '' then redis.call('SET', KEYS[2], ARGV[2], 'PX', ARGV[3]) end
if redis.call('GET', KEYS[1]) == ARGV[1] then redis.call('DEL', KEYS[1]) end
return 1
"""


def encode(result: Answer | Pass) -> str:
    if isinstance(result, Answer):
        return json.dumps(
            {
                "answer": int(result.action),
                "confidence": result.confidence,
                "rationale": result.rationale,
                "source": result.source,
                "model": result.model,
                "margin": result.margin,
            }
        )
    return json.dumps({"pass": result.reason, "failed": result.failed, "detail": result.detail})


def decode(raw: bytes | str) -> Answer | Pass:
    record: dict[str, Any] = json.loads(raw)
    if "answer" in record:
        return Answer(
            action=Action(record["answer"]),
            confidence=float(record["confidence"]),
            rationale=record.get("rationale"),
            source=record.get("source", ""),
            model=record.get("model", ""),
            margin=record.get("margin"),
        )
    return Pass(reason=record["pass"], failed=bool(record["failed"]), detail=record["detail"])


class Flights:
    """The store's single-flight locks, for one process's LLM links (every command through
    :meth:`~oracle_service.store.connection.RedisStore.arun`: none holds the event loop)."""

    def __init__(self, store: RedisStore, lock_s: float) -> None:
        """``lock_s``: [s] a lock lives unless renewed (``ORACLE_FLIGHT_LOCK_S``; its owner
        renews it every third of that while it asks, however long the call); only a waiter
        whose owner died waits that long."""
        self.store = store
        self.lock_ms = str(int(lock_s * 1000))
        self.result_ms = str(int(RESULT_TTL_S * 1000))
        self._take = store.script(_TAKE)
        self._renew = store.script(_RENEW)
        self._give_back = store.script(_GIVE_BACK)
        self.backlog = Backlog(store, "single-flight")  # give-backs Redis could not take yet
        self._giving: set[asyncio.Task[None]] = set()  # give-backs under way (shielded)
        self.joined = 0  # asks answered by another replica's call
        self.taken_over = 0  # locks taken after their owner went away without a result

    async def run(self, name: str, ask: Callable[[], Awaitable[Answer | Pass]]) -> Answer | Pass:
        """``ask()`` unless another replica is asking the same ``name``: then its result."""
        keys = [key("flight", name), key("flight", name, "result")]
        token = f"{self.store.replica}:{secrets.token_hex(6)}"
        waited = False
        while True:
            try:
                got = await self.store.arun(
                    "a single-flight lock",
                    lambda c: self._take(keys=keys, args=[token, self.lock_ms], client=c),
                )
            except StoreUnavailable:
                return await ask()  # the ledger fails closed: no spend unrecorded
            if isinstance(got, bytes | str):
                self.joined += 1
                return decode(got)
            if got == 1:
                self.taken_over += waited
                break
            waited = True
            await asyncio.sleep(POLL_S)
        renew = asyncio.create_task(self._renewing(keys[0], token))
        result: Answer | Pass | None = None
        try:
            result = await ask()
            return result
        finally:
            renew.cancel()
            encoded = encode(result) if result is not None else ""
            # Shielded: a caller cancelled now does not take the waiters' result with it.
            giving = asyncio.ensure_future(self._give(keys, token, encoded))
            self._giving.add(giving)
            giving.add_done_callback(self._giving.discard)
            await asyncio.shield(giving)

    async def _give(self, keys: list[str], token: str, encoded: str) -> None:
        """Give the lock back with the result; never raises (an answer paid for is returned
        whatever Redis says): what Redis cannot take now waits in the backlog (idempotent)."""
        what = "giving back a single-flight lock"

        def give(c: Client) -> Awaitable[object]:
            return self._give_back(keys=keys, args=[token, encoded, self.result_ms], client=c)

        if len(self.backlog):  # in order: nothing overtakes what waits
            self.backlog.add(what, give)
            return
        try:
            await self.store.arun(what, give)
        except StoreUnavailable:  # said by the store; the lock expires if this never runs
            self.backlog.add(what, give)
        except Exception:  # pragma: no cover - a bug must not cost the answer
            log.exception("giving back the single-flight lock %s failed", keys[0])

    async def aclose(self) -> None:
        """Give back what waits, for a second at most (the locks expire by themselves)."""
        if self._giving:
            await asyncio.gather(*self._giving, return_exceptions=True)
        await self.backlog.aclose(timeout=1.0)

    async def _renewing(self, lock: str, token: str) -> None:
        every = int(self.lock_ms) / 3000
        while True:
            await asyncio.sleep(every)
            try:
                await self.store.arun(
                    "renewing a lock",
                    lambda c: self._renew(keys=[lock], args=[token, self.lock_ms], client=c),
                )
            except StoreUnavailable:
                pass
            except Exception:  # pragma: no cover - a bug must not end the call it guards
                log.exception("renewing the single-flight lock %s failed", lock)
            honour_cancel()
