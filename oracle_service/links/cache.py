"""The ``cache`` link: answers it has seen before, read through the
:class:`~oracle_service.cache.front.AnswerCache` (its memory front, then its store: the
diskcache of the cache directory or the shared store's answers)."""

from __future__ import annotations

from oracle_service.cache.front import AnswerCache
from oracle_service.contract.schemas import LinkStatus
from oracle_service.links.base import Answer, Link, Pass, Query


class CacheLink(Link):
    name = "cache"

    def __init__(self, store: AnswerCache) -> None:
        self.store = store

    @property
    def available(self) -> bool:
        return self.store.available

    def status(self) -> LinkStatus:
        if not self.store.available:
            return LinkStatus(available=False, detail=self.store.error or "no cache")
        self.store.count_soon()  # the count shown is at most a second old
        return LinkStatus(
            available=True, detail=f"{self.store.where}, {self.store.entries} entries"
        )

    async def answer(self, query: Query) -> Answer | Pass:
        (answer,) = await self.store.aget_many([query.prompt_id])
        if answer is None:
            self.store.misses += 1
            return Pass(reason="miss")
        self.store.hits += 1
        return answer

    async def answer_many(self, queries: list[Query]) -> list[Answer | Pass]:
        answers = await self.store.aget_many([query.prompt_id for query in queries])
        hits = sum(answer is not None for answer in answers)
        self.store.hits += hits
        self.store.misses += len(answers) - hits
        return [answer if answer is not None else Pass(reason="miss") for answer in answers]

    async def aclose(self) -> None:
        await self.store.aclose()
