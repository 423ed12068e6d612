"""What a replica shares through ``ORACLE_STORE``: the pieces of state the app builds on Redis.

:func:`open_shared` gives None when the setting is unset (the embedded files, as before), else
a :class:`Shared` whose parts stand in for their embedded twins: the answers under the
:class:`~oracle_service.backends.cache.AnswerCache`, the
:class:`~oracle_service.budget.redis.RedisBudgetLedger` for the SQLite ledger, the
:class:`~oracle_service.store.flight.Flights` beside each LLM link's own single-flight, and,
once the chain exists, the :class:`~oracle_service.chain_config.redis.SharedChain` behind
``PUT /backend``. The label jobs and the teacher's queue are built on the same
:attr:`Shared.store` (:mod:`oracle_service.wiring`): one replica id, one breaker. Nothing here
talks to Redis at once: a replica starts while Redis is away, and each part works as soon as
Redis answers.
"""

from __future__ import annotations

from dataclasses import dataclass

from oracle_service.budget.redis import RedisBudgetLedger
from oracle_service.cache.redis import SharedAnswers
from oracle_service.chain import AnswerChain
from oracle_service.chain_config.redis import SharedChain
from oracle_service.settings import Settings
from oracle_service.store.connection import RedisStore
from oracle_service.store.flight import Flights


@dataclass
class Shared:
    store: RedisStore
    answers: SharedAnswers
    flights: Flights

    def ledger(self, settings: Settings) -> RedisBudgetLedger:
        return RedisBudgetLedger(
            self.store, limit_usd=settings.budget_usd, limit_calls=settings.budget_calls
        )

    def chain_config(self, chain: AnswerChain) -> SharedChain:
        """The stored chain configuration that ``chain`` follows once started."""
        return SharedChain(self.store, chain)

    async def aclose(self) -> None:
        await self.answers.aclose()
        await self.flights.aclose()
        await self.store.aclose()


def open_shared(settings: Settings) -> Shared | None:
    if settings.store is None:
        return None
    store = RedisStore(settings.store, heartbeat_s=settings.store_heartbeat_s)
    return Shared(
        store=store,
        answers=SharedAnswers(store),
        flights=Flights(store, lock_s=settings.flight_lock_s),
    )
