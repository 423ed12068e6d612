"""The LLM budget: one ledger of limits, reservations and spend, shared by every process.

* :mod:`~oracle_service.budget.protocol`: :class:`Ledger`, the protocol both ledgers satisfy,
  and its values (:class:`Usage`, :class:`Reservation`, :class:`BudgetState`);
* :mod:`~oracle_service.budget.embedded`: :class:`BudgetLedger`, a SQLite file in the cache
  directory; :mod:`~oracle_service.budget.owner`: :class:`Owner`, the lock by which that ledger
  tells a killed process's reservations from those of a process that still runs;
* :mod:`~oracle_service.budget.redis`: ``RedisBudgetLedger``, in the shared store
  (``ORACLE_STORE``; imported by its module path only, so that the embedded service never
  loads the Redis client);
* :mod:`~oracle_service.budget.pricing`: :class:`Price` and the prices of the LLM links;
* :mod:`~oracle_service.budget.schemas`: the v1 contract of ``GET /budget`` and
  ``PUT /budget``.
"""

from oracle_service.budget.embedded import BudgetLedger
from oracle_service.budget.pricing import Price
from oracle_service.budget.protocol import (
    NO_USAGE,
    UNSET,
    BudgetState,
    Ledger,
    Reservation,
    Unset,
    Usage,
)

__all__ = [
    "NO_USAGE",
    "UNSET",
    "BudgetLedger",
    "BudgetState",
    "Ledger",
    "Price",
    "Reservation",
    "Unset",
    "Usage",
]
