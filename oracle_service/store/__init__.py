"""The shared store of ``ORACLE_STORE=redis://...``: what every concept's Redis implementation
stands on.

* :mod:`~oracle_service.store.connection`: the replica's one :class:`RedisStore` (its asyncio
  client, replica id, heartbeat and breaker) and the :func:`key` names;
* :mod:`~oracle_service.store.backlog`: the :class:`Backlog` of writes that wait for Redis;
* :mod:`~oracle_service.store.health`: what Redis's errors mean (unreachable, refusing, a
  fault) and saying each change once;
* :mod:`~oracle_service.store.flight`: single-flight of LLM calls across replicas.

The stores themselves stand beside their embedded twins, one folder per concept
(``budget/``, ...), each a ``redis`` module next to an ``embedded`` one, both satisfying the
concept's ``protocol``.
"""

from oracle_service.store.backlog import Backlog
from oracle_service.store.connection import RedisStore, connect, key, redacted

__all__ = ["Backlog", "RedisStore", "connect", "key", "redacted"]
