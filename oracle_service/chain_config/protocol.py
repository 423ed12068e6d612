"""Where the answer chain's configuration lives: the protocol ``PUT /backend`` and
``GET /backend`` go through, whichever store the service runs.

A configuration is the chain, the surrogate's threshold, the mode and the surrogate model file
(:class:`~oracle_service.domain.chain.ChainConfig` and a path). Two implementations, each used
through this protocol alone:

* :class:`~oracle_service.chain_config.embedded.LocalChainConfig`: this process's chain, in
  memory (no I/O: every method completes inline); a restart starts from the environment's
  configuration (``ORACLE_CHAIN``, ``ORACLE_SURROGATE_*``, ``ORACLE_CHAIN_MODE``);
* :class:`~oracle_service.chain_config.redis.SharedChain`: one configuration in the shared store
  (``ORACLE_STORE``) that every replica follows, adopted at start unless the environment
  changed since (every command awaited on the store's asyncio client).

Errors: :meth:`ChainConfigStore.check_writable` and :meth:`ChainConfigStore.publish` of the
shared store raise :class:`~oracle_service.errors.StoreUnavailable` (a refusal its subclass
``StoreRefused``) while Redis is away or refuses writes (``PUT /backend`` answers 503 then, with
nothing changed); :meth:`ChainConfigStore.refresh` never raises for Redis away (the replica
keeps serving what it has).
"""

from __future__ import annotations

from typing import Protocol

from oracle_service.domain.chain import ChainConfig


class ChainConfigStore(Protocol):
    """The chain configuration that ``PUT /backend`` changes and every process serves."""

    async def start(self) -> None:
        """Take up the stored configuration (or store this process's), then keep to it."""
        ...

    async def refresh(self) -> None:
        """Install the stored configuration now if it is newer than the one served here."""
        ...

    async def check_writable(self) -> None:
        """Raise unless a change could be stored now (before anything of it is made here)."""
        ...

    async def publish(self, config: ChainConfig, surrogate_path: str | None) -> None:
        """Store ``config`` (already checked) for every process and install it here."""
        ...

    async def aclose(self) -> None:
        """Stop keeping to the stored configuration."""
        ...
