"""The answer chain's configuration as ``PUT /backend`` stores it.

* :mod:`~oracle_service.chain_config.protocol`: :class:`ChainConfigStore`, the protocol both
  satisfy;
* :mod:`~oracle_service.chain_config.embedded`: :class:`LocalChainConfig`, this process's chain;
* :mod:`~oracle_service.chain_config.redis`: ``SharedChain``, one configuration in the shared
  store that every replica follows (``ORACLE_STORE``; imported by its module path only).
"""

from oracle_service.chain_config.embedded import LocalChainConfig
from oracle_service.chain_config.protocol import ChainConfigStore

__all__ = ["ChainConfigStore", "LocalChainConfig"]
