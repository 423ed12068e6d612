"""The embedded chain configuration: this process's own, in memory.

:class:`LocalChainConfig` satisfies :class:`~oracle_service.chain_config.protocol.ChainConfigStore`
with no I/O (every method completes inline): ``PUT /backend`` swaps the chain of this process
(:meth:`~oracle_service.domain.chain.AnswerChain.swap`, one reference), and a restart starts from
the environment's configuration again.
"""

from __future__ import annotations

from oracle_service.domain.chain import AnswerChain, ChainConfig


class LocalChainConfig:
    """The chain of this process, changed in place."""

    def __init__(self, chain: AnswerChain) -> None:
        self.chain = chain

    async def start(self) -> None:
        """Nothing stored to take up: the environment's configuration is the chain's."""

    async def refresh(self) -> None:
        """Nothing stored elsewhere: the chain here is the configuration."""

    async def check_writable(self) -> None:
        """Memory always takes a change."""

    async def publish(self, config: ChainConfig, surrogate_path: str | None) -> None:
        """Install ``config`` (the model file, if any, is loaded already)."""
        if config != self.chain.config:
            self.chain.swap(config)

    async def aclose(self) -> None:
        """Nothing to stop."""
