"""What a link that labels in batches offers: many observations sent at once to a provider's
asynchronous batch API, answered later (hours), at a discount.

The caller (a ``/label`` job) knows nothing of the provider: it hands the link its pending
items, each with a key of its own, and a :class:`BatchSink` that stores what happens. The link

1. answers at once, through ``sink.done``, the items whose prompt the cache already holds;
2. sends the remaining distinct prompts as one batch (after reserving its worst case in the
   budget) and gives the batch id to ``sink.sent`` before anything else happens, so that a
   restarted caller passes it back as ``sink.batch_id`` and the same batch is polled, not paid
   for again;
3. polls until the batch has ended, then parses each result, writes the answer to the cache and
   the distillation log, and reports the items through ``sink.done`` / ``sink.failed``;
4. settles the budget with the real usage.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Sequence
from typing import TYPE_CHECKING

from oracle_service.contract.schemas import Observation
from oracle_service.links.base import Answer

if TYPE_CHECKING:
    from oracle_service.cache import AnswerCache


class BatchSink(ABC):
    """Where a batch's progress goes (a job's store)."""

    #: The id of a batch sent earlier for these items (before a restart), or None.
    batch_id: str | None = None

    @abstractmethod
    async def sent(self, batch_id: str) -> None:
        """Remember the batch id (durably: a restart polls this batch)."""

    @abstractmethod
    async def done(self, items: list[tuple[int, Answer]]) -> None:
        """Items answered (``Answer.source`` names who answered: ``cache`` or the link)."""

    @abstractmethod
    async def failed(self, items: list[tuple[int, str]]) -> None:
        """Items that got no answer, with the reason."""


class BatchLabeler(ABC):
    """A link that can label through a batch API (mixed into a :class:`Link`)."""

    @abstractmethod
    async def label_batch(
        self,
        items: Sequence[tuple[int, Observation]],
        sink: BatchSink,
        *,
        cache: AnswerCache | None,
        poll_interval: float,  # [s] between polls of the batch
    ) -> None:
        """Label ``items`` (key, observation) as described in the module docstring."""
