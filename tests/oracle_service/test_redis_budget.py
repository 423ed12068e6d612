"""What only the ledger in Redis has, beyond the contract both ledgers keep
(``tests/oracle_service/contracts/test_ledger.py``): a replica's death found by its heartbeat, a
settlement replayed, Redis killed between a reservation and its settlement, a reply lost, and a
caller cancelled while Redis does not answer.
"""

from __future__ import annotations

import asyncio
import signal
import time
from typing import TYPE_CHECKING

import pytest

from oracle_service.budget import Reservation, Usage
from oracle_service.budget.redis import RedisBudgetLedger
from oracle_service.errors import StoreUnavailable
from oracle_service.store.connection import RedisStore

if TYPE_CHECKING:
    from tests.helpers.servers import RedisServer


async def _closed(*ledgers: RedisBudgetLedger) -> None:
    for ledger in ledgers:
        await ledger.aclose()
        await ledger.store.aclose()


async def _drained(ledger: RedisBudgetLedger, timeout: float = 10.0) -> None:
    deadline = time.monotonic() + timeout
    while len(ledger.backlog) and time.monotonic() < deadline:
        await asyncio.sleep(0.05)
    assert len(ledger.backlog) == 0


def test_a_dead_replicas_reservations_become_uncertain_and_its_late_settle_corrects(
    redis_server: RedisServer,
) -> None:
    async def body() -> None:
        alive = RedisBudgetLedger(RedisStore(redis_server.url, heartbeat_s=1.0))
        ghost_store = RedisStore(redis_server.url, heartbeat_s=1.0, replica="ghost")
        ghost = RedisBudgetLedger(ghost_store)
        held = await ghost.reserve(0.5)
        assert held is not None
        assert (await alive.state()).reserved_usd == pytest.approx(0.5)
        await asyncio.to_thread(ghost_store._stop_heartbeat)  # as when it is SIGKILLed
        await asyncio.sleep(1.3)  # past its heartbeat
        s = await alive.state()
        # Maybe billed: counted against the limit as uncertain spend, and as a call, never free.
        assert s.reserved_usd == 0 and s.uncertain_usd == pytest.approx(0.5) and s.calls == 1
        # The replica was only cut off and settles now: the worst case gives way to the cost.
        await ghost.settle(held, 0.125, Usage(7, 3))
        s = await alive.state()
        assert (s.uncertain_usd, s.spent_usd, s.calls) == (0.0, pytest.approx(0.125), 1)
        assert s.usage == Usage(7, 3)
        await ghost.settle(held, 0.125, Usage(7, 3))  # a replay of the same one counts once
        assert (await alive.state()).spent_usd == pytest.approx(0.125)
        await _closed(alive, ghost)

    asyncio.run(body())


def test_redis_killed_between_reserve_and_settle_loses_no_spend(
    redis_server: RedisServer,
) -> None:
    async def body() -> None:
        ledger = RedisBudgetLedger(RedisStore(redis_server.url, retry_interval=0.1), limit_calls=10)
        before = await ledger.reserve(0.2)
        assert before is not None
        redis_server.kill()
        with pytest.raises(StoreUnavailable, match="unreachable"):
            await ledger.reserve(0.2)  # fail closed: no call without a record of it
        with pytest.raises(StoreUnavailable):
            await ledger.state()
        await ledger.settle(before, 0.05, Usage(3, 2))  # the call came back while Redis was down
        await ledger.charge(0.01, Usage(1, 1))
        assert len(ledger.backlog) >= 2
        redis_server.start()
        await _drained(ledger)
        s = await ledger.state()
        # Both writes arrived once; the reservation refused while Redis was down left nothing.
        assert (s.calls, s.reserved_calls, s.spent_usd) == (2, 0, pytest.approx(0.06))
        assert s.usage == Usage(4, 3)
        await _closed(ledger)

    asyncio.run(body())


def test_a_reservation_found_after_its_reply_was_lost_is_kept_once(
    redis_server: RedisServer,
) -> None:
    async def body() -> None:
        ledger = RedisBudgetLedger(RedisStore(redis_server.url), limit_calls=5)
        r = await ledger.reserve(0.1)
        assert isinstance(r, Reservation)
        # What redis-py's retry does when the reply was lost: the same reservation id again.
        args = [str(r.id), "100000000", "1", ledger.store.replica, "10000"]
        assert await ledger._reserve(keys=ledger.keys, args=args) == 1
        s = await ledger.state()
        assert s.reserved_calls == 1 and s.reserved_usd == pytest.approx(0.1)
        await _closed(ledger)

    asyncio.run(body())


def test_a_caller_cancelled_while_redis_is_silent_leaves_nothing_reserved_and_settles(
    redis_server: RedisServer,
) -> None:
    """A request given up (its client went away) during its reservation or its settlement, with
    Redis stopped (SIGSTOP) meanwhile: the loop is never held, the reservation it may have made
    is released once Redis answers again, and a settlement under way runs to its end."""

    async def body() -> None:
        ledger = RedisBudgetLedger(RedisStore(redis_server.url), limit_calls=5)
        held = await ledger.reserve(0.3)
        assert held is not None
        assert redis_server.proc is not None
        redis_server.proc.send_signal(signal.SIGSTOP)
        try:
            reserving = asyncio.create_task(ledger.reserve(0.2))
            settling = asyncio.create_task(ledger.settle(held, 0.1, Usage(2, 2)))
            ticks = 0
            for _ in range(10):  # the loop keeps turning while both wait on Redis
                await asyncio.sleep(0.01)
                ticks += 1
            assert ticks == 10 and not reserving.done() and not settling.done()
            reserving.cancel()
            settling.cancel()
            for task in (reserving, settling):
                with pytest.raises(asyncio.CancelledError):
                    await task
        finally:
            redis_server.proc.send_signal(signal.SIGCONT)
        deadline = time.monotonic() + 15
        while time.monotonic() < deadline:
            s = await ledger.state()
            if s.calls == 1 and not len(ledger.backlog):
                break
            await asyncio.sleep(0.1)
        s = await ledger.state()
        assert (s.reserved_calls, s.reserved_usd) == (0, 0)  # the cancelled one was released
        assert (s.calls, s.spent_usd, s.usage) == (1, pytest.approx(0.1), Usage(2, 2))
        await _closed(ledger)

    asyncio.run(body())
