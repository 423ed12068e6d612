"""The contract of :class:`oracle_service.budget.Ledger`, run on both ledgers: the SQLite file
(``BudgetLedger``) and a real redis-server (``RedisBudgetLedger``).

Return values, errors, exactness under concurrency (tasks of one loop, and processes), and a
restart: the process (a new handle on the same file or store) and, for Redis, the server itself
(its append-only file replayed).
"""

from __future__ import annotations

import asyncio
import multiprocessing
from collections.abc import Awaitable, Callable
from pathlib import Path
from typing import Any

import pytest

from oracle_service.budget import BudgetLedger, Ledger, Usage
from oracle_service.budget.redis import RedisBudgetLedger
from oracle_service.store.connection import RedisStore
from tests.helpers.stores import both_implementations


class Ledgers:
    """Opens ledgers of one kind on one place (a directory, or a redis-server); a second
    :meth:`open` is another process's (or replica's) handle on the same ledger."""

    def __init__(self, kind: str, directory: Path, server: Any = None) -> None:
        self.kind = kind
        self.directory = directory
        self.server = server
        self.opened: list[Ledger] = []

    @property
    def where(self) -> str:
        return self.server.url if self.server is not None else str(self.directory)

    async def open(self, **limits: Any) -> Ledger:
        ledger = open_ledger(self.kind, self.where, **limits)
        self.opened.append(ledger)
        return ledger

    async def close(self) -> None:
        for ledger in self.opened:
            await close_ledger(ledger)
        self.opened.clear()

    async def restart(self) -> None:
        """Every handle closed (the processes end); for Redis the server restarts too."""
        await self.close()
        if self.server is not None:
            self.server.restart()

    def run(self, body: Callable[[Ledgers], Awaitable[None]]) -> None:
        async def main() -> None:
            try:
                await body(self)
            finally:
                await self.close()

        asyncio.run(main())


def open_ledger(kind: str, where: str, **limits: Any) -> Ledger:
    if kind == "sqlite":
        return BudgetLedger(Path(where), **limits)
    return RedisBudgetLedger(RedisStore(where), **limits)


async def close_ledger(ledger: Ledger) -> None:
    await ledger.aclose()
    if isinstance(ledger, RedisBudgetLedger):
        await ledger.store.aclose()


ledgers = both_implementations(
    "sqlite", lambda kind, tmp, server: Ledgers(kind, tmp / "cache", server)
)


def test_reserve_settle_and_state_return_what_was_done(ledgers: Ledgers) -> None:
    async def body(ledgers: Ledgers) -> None:
        ledger = await ledgers.open(limit_usd=1.0, limit_calls=3)
        r = await ledger.reserve(0.4)
        assert r is not None and r.usd == pytest.approx(0.4) and r.calls == 1
        s = await ledger.state()
        assert (s.reserved_usd, s.reserved_calls, s.remaining_usd, s.remaining_calls) == (
            pytest.approx(0.4),
            1,
            pytest.approx(0.6),
            2,
        )
        assert await ledger.settle(r, 0.1, Usage(100, 20, 5, 7)) is None
        s = await ledger.state()
        assert s.spent_usd == pytest.approx(0.1) and s.reserved_usd == 0 and s.calls == 1
        assert s.usage == Usage(100, 20, 5, 7)
        await ledger.charge(0.05, Usage(1, 2), calls=2)  # a batch whose reservation is gone
        s = await ledger.state()
        assert (s.spent_usd, s.calls, s.usage) == (pytest.approx(0.15), 3, Usage(101, 22, 5, 7))

    ledgers.run(body)


def test_limits_refuse_count_and_release(ledgers: Ledgers) -> None:
    async def body(ledgers: Ledgers) -> None:
        ledger = await ledgers.open(limit_calls=2, limit_usd=1.0)
        a, b = await ledger.reserve(0.0), await ledger.reserve(0.0)
        assert a is not None and b is not None
        assert await ledger.reserve(0.0) is None  # both slots reserved
        await ledger.settle(a, 0.0)
        assert await ledger.reserve(0.0) is None  # a used one, b still reserved
        await ledger.release(b)
        c = await ledger.reserve(0.7)
        assert c is not None
        await ledger.settle(c, 0.0, uncertain=True)  # timed out: maybe billed
        s = await ledger.state()
        assert s.spent_usd == 0 and s.uncertain_usd == pytest.approx(0.7) and s.calls == 2
        s = await ledger.update(limit_calls=None)
        assert s.limit_calls is None and s.remaining_calls is None
        assert s.limit_usd == pytest.approx(1.0)  # a limit not named stays as it was
        assert await ledger.reserve(0.4) is None  # 0.7 uncertain + 0.4 > 1.0
        assert await ledger.reserve(0.3) is not None
        assert (await ledger.state()).refused == 3

    ledgers.run(body)


def test_bad_amounts_are_refused_naming_them(ledgers: Ledgers) -> None:
    async def body(ledgers: Ledgers) -> None:
        ledger = await ledgers.open(limit_calls=2)
        with pytest.raises(ValueError, match="negative amounts"):
            await ledger.reserve(-0.1)
        with pytest.raises(ValueError, match="negative amounts"):
            await ledger.reserve(0.1, calls=-1)
        s = await ledger.state()
        assert (s.reserved_calls, s.refused, s.calls) == (0, 0, 0)  # nothing counted

    ledgers.run(body)


def test_concurrent_reservations_never_pass_the_limit(ledgers: Ledgers) -> None:
    """Many tasks of one loop on two handles (two replicas, or two processes' files): exactly
    the limit is granted, whatever the interleaving."""

    async def body(ledgers: Ledgers) -> None:
        handles = [await ledgers.open(limit_usd=1.0, limit_calls=25) for _ in range(2)]

        async def call(ledger: Ledger) -> bool:
            r = await ledger.reserve(0.01)
            if r is None:
                return False
            await asyncio.sleep(0)  # the request: others reserve meanwhile
            await ledger.settle(r, 0.01, Usage(1, 1))
            return True

        granted = await asyncio.gather(*(call(handles[i % 2]) for i in range(60)))
        s = await handles[0].state()
        assert sum(granted) == 25 == s.calls  # 60 asked for, exactly the limit granted
        assert s.refused == 60 - 25 and s.reserved_calls == 0
        assert s.usage == Usage(25, 25) and s.spent_usd == pytest.approx(0.25)

    ledgers.run(body)


def _hammer(kind: str, where: str, tries: int, out: Any) -> None:
    async def main() -> int:
        ledger = open_ledger(kind, where, limit_usd=1.0, limit_calls=50)
        won = 0
        for _ in range(tries):
            r = await ledger.reserve(0.03)
            if r is not None:
                await ledger.settle(r, 0.02, Usage(1, 1))
                won += 1
        await close_ledger(ledger)
        return won

    out.put(asyncio.run(main()))


@pytest.mark.slow  # four processes
def test_processes_sharing_a_ledger_never_pass_the_limit(ledgers: Ledgers) -> None:
    ctx = multiprocessing.get_context("spawn")
    out = ctx.Queue()
    args = (ledgers.kind, ledgers.where, 40, out)
    procs = [ctx.Process(target=_hammer, args=args) for _ in range(4)]
    for p in procs:
        p.start()
    won = sum(out.get(timeout=120) for _ in procs)
    for p in procs:
        p.join(timeout=60)

    async def body(ledgers: Ledgers) -> None:
        s = await (await ledgers.open(limit_usd=1.0, limit_calls=50)).state()
        assert won == s.calls and s.reserved_calls == 0
        assert s.calls <= 50 and s.spent_usd <= 1.0 + 1e-9
        # Every call reserved 0.03 but cost 0.02: the USD limit admits up to 49 calls at the end
        # (0.98 spent + 0.03 > 1.0 is refused), the call limit 50.
        assert s.calls >= 45 and s.spent_usd == pytest.approx(0.02 * s.calls)
        assert s.refused == 160 - s.calls

    ledgers.run(body)


def test_the_ledger_survives_a_restart_and_keeps_the_environment_rule(ledgers: Ledgers) -> None:
    async def body(ledgers: Ledgers) -> None:
        first = await ledgers.open(limit_usd=5.0)
        r = await first.reserve(1.0)
        assert r is not None
        await first.settle(r, 0.25, Usage(10, 1))
        await first.update(limit_usd=10.0)  # PUT /budget
        await ledgers.restart()
        second = await ledgers.open(limit_usd=5.0)  # same environment: the PUT's limit stands
        s = await second.state()
        assert s.limit_usd == pytest.approx(10.0) and s.spent_usd == pytest.approx(0.25)
        assert s.usage == Usage(10, 1) and s.calls == 1
        third = await ledgers.open(limit_usd=7.0)  # the environment changed: it wins
        assert (await third.state()).limit_usd == pytest.approx(7.0)
        assert (await second.state()).limit_usd == pytest.approx(7.0)  # every handle sees it
        s = await second.update(reset=True)
        assert (s.spent_usd, s.calls, s.usage, s.limit_usd) == (0.0, 0, Usage(), 7.0)
        assert (await third.state()).spent_usd == 0.0

    ledgers.run(body)


def test_a_reservation_held_by_a_handle_that_closed_becomes_uncertain(ledgers: Ledgers) -> None:
    """Its process ended while its call was out: maybe billed, never free, never lost."""

    async def body(ledgers: Ledgers) -> None:
        gone = await ledgers.open(limit_calls=5)
        assert await gone.reserve(0.25) is not None
        await ledgers.close()  # the process ends (for Redis it leaves the replicas' set)
        s = await (await ledgers.open(limit_calls=5)).state()
        assert (s.reserved_calls, s.reserved_usd) == (0, 0)
        assert s.uncertain_usd == pytest.approx(0.25) and s.spent_usd == 0
        assert s.calls == 1 and s.remaining_calls == 4

    ledgers.run(body)
