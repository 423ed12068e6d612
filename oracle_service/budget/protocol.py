"""The budget ledger's protocol and its values: what the LLM links, ``/budget`` and the teacher
queue rely on, whichever ledger the service runs.

Every LLM request goes through three steps:

1. :meth:`Ledger.reserve` its worst-case cost (one call, and the price of every input byte as a
   token at the dearest input rate plus ``max_tokens`` of output): None, the refusal counted,
   and the link passes, when ``spent + reserved + uncertain + worst`` would exceed a limit;
2. the request;
3. :meth:`Ledger.settle` with the real usage priced from the table, or with nothing when the
   provider answered with an error (errors are not billed). A request that timed out may or
   may not have been billed: ``uncertain=True`` moves its worst case to ``uncertain``, which
   counts against the limit but not as spend, so the limit holds whatever the provider did.

Two implementations, each used through this protocol alone:

* :class:`~oracle_service.budget.embedded.BudgetLedger`, one SQLite file in the cache
  directory: its methods complete inline (a local file's transaction, as the embedded stores
  have always run on the loop);
* :class:`~oracle_service.budget.redis.RedisBudgetLedger`, in the shared store
  (``ORACLE_STORE``): every method awaits Redis through the asyncio client.

Errors, the same for both: a negative amount is :class:`ValueError`; a ledger that cannot
record (a full disk: :class:`~oracle_service.errors.StorageFull`; Redis away or refusing
writes: :class:`~oracle_service.errors.StoreUnavailable`) raises from :meth:`Ledger.reserve`,
:meth:`Ledger.state` and :meth:`Ledger.update`, so that no call goes out whose spend could not
be recorded. :meth:`Ledger.settle`, :meth:`Ledger.charge` and :meth:`Ledger.release` of the
shared ledger never raise for Redis away (the write waits in memory and is replayed); the
embedded ledger's raise StorageFull.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass
from typing import Protocol


@dataclass(frozen=True, slots=True)
class Usage:
    input_tokens: int = 0
    output_tokens: int = 0
    cache_write_tokens: int = 0
    cache_read_tokens: int = 0

    def __add__(self, other: Usage) -> Usage:
        return Usage(
            self.input_tokens + other.input_tokens,
            self.output_tokens + other.output_tokens,
            self.cache_write_tokens + other.cache_write_tokens,
            self.cache_read_tokens + other.cache_read_tokens,
        )


NO_USAGE = Usage()


@dataclass(frozen=True, slots=True)
class Reservation:
    id: int | str  # an integer row id in SQLite, a random hex id in the shared store
    usd: float
    calls: int


@dataclass(frozen=True, slots=True)
class BudgetState:
    limit_usd: float | None
    limit_calls: int | None
    spent_usd: float
    reserved_usd: float
    uncertain_usd: float
    calls: int
    reserved_calls: int
    refused: int
    usage: Usage

    @property
    def remaining_usd(self) -> float | None:
        if self.limit_usd is None:
            return None
        return max(self.limit_usd - self.spent_usd - self.reserved_usd - self.uncertain_usd, 0.0)

    @property
    def remaining_calls(self) -> int | None:
        if self.limit_calls is None:
            return None
        return max(self.limit_calls - self.calls - self.reserved_calls, 0)


class Unset(enum.Enum):
    """A limit :meth:`Ledger.update` leaves as it is (None means unlimited)."""

    UNSET = "unset"


UNSET = Unset.UNSET


class Ledger(Protocol):
    """Limits in calls and USD, and what was reserved, spent and maybe spent against them."""

    #: Where the ledger lives, for messages ("the budget ledger in redis at ...").
    where: str

    async def reserve(self, usd: float, calls: int = 1) -> Reservation | None:
        """Reserve a call's worst case; None (and the refusal counted) when it does not fit."""
        ...

    async def settle(
        self,
        reservation: Reservation,
        usd: float,
        usage: Usage = NO_USAGE,
        calls: int | None = None,
        uncertain: bool = False,
    ) -> None:
        """Replace the reservation by what the call really cost (or, ``uncertain``, its worst
        case as uncertain spend). ``calls`` defaults to the reserved count."""
        ...

    async def charge(self, usd: float, usage: Usage = NO_USAGE, calls: int = 1) -> None:
        """Record spend that happened without a live reservation (a Message Batch submitted
        before a restart, whose reservation went with the process that made it)."""
        ...

    async def release(self, reservation: Reservation) -> None:
        """Give a reservation back unused (the request was never sent)."""
        ...

    async def state(self) -> BudgetState:
        """The ledger as every process (replica) that shares it sees it."""
        ...

    async def update(
        self,
        limit_usd: float | Unset | None = UNSET,
        limit_calls: int | Unset | None = UNSET,
        reset: bool = False,
    ) -> BudgetState:
        """Change the limits (None = unlimited) and/or zero the spend and counters."""
        ...

    async def aclose(self) -> None:
        """Let go (what is reserved still is becomes a dead owner's, counted as maybe billed)."""
        ...
