"""Pages of a label job answered in a worker process, when the job's links need only the CPU.

The cache and the heuristic answer an item in a fraction of a millisecond, all of it Python:
in the service's event loop (or in a thread, which holds the GIL while it works) that competes
with every request of the hot routes. A job whose chain is the cache and the heuristic alone
therefore hands its items, a page at a time, to one worker process, which answers them on
another core with the same chain code: its own :class:`~oracle_service.domain.chain.AnswerChain`
over the same cache directory (diskcache is process-safe; answers never change, so the service's
in-memory front stays valid; an item is in the cache before its page's results come back) and
the heuristic. The service's loop only sends pages and
receives their results, which the job writes as before.

The worker is started (``spawn``: the service has threads) when the first such page comes, and
ends with the service (a thread of its own watches the service's process, so a killed service
leaves no worker behind). If it dies, the job in hand ends ``failed`` with the reason (and a big
``POST /label`` then is a 503), the next call starts a new worker, and the failed job resumes
like any other (``POST /label/{job_id}/resume``).
"""

from __future__ import annotations

import asyncio
import multiprocessing
import multiprocessing.connection
import os
import threading
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TypeVar

from oracle_service.cache import AnswerCache
from oracle_service.contract.body import validate_body
from oracle_service.contract.schemas import LINK_NAMES, LabelRequest, Observation, Recommendation
from oracle_service.domain.chain import AnswerChain, ChainConfig
from oracle_service.errors import BackendUnavailable
from oracle_service.links.base import Link
from oracle_service.links.cache import CacheLink
from oracle_service.links.heuristic import HeuristicLink
from oracle_service.links.unavailable import UnavailableLink
from oracle_service.metrics import Metrics

#: The links a worker process can run: those that need neither the network nor the budget.
CPU_LINKS = frozenset({"cache", "heuristic"})

#: How much lower the worker's CPU priority is than the service's (``nice``).
NICENESS = 10

T = TypeVar("T")

#: An answered item (index, action, label, source).
Row = tuple[int, int, str, str]


@dataclass(frozen=True, slots=True)
class ParsedLabel:
    """A validated ``POST /label`` body: each item's observation as JSON text, ready to store."""

    items: list[str]
    backend: str | None
    mode: str


def parse_label(body: bytes) -> ParsedLabel:
    """Validate a ``POST /label`` body (in whichever process calls it)."""
    request = validate_body(body, LabelRequest)
    return ParsedLabel([o.model_dump_json() for o in request.items], request.backend, request.mode)


_chain: AnswerChain | None = None  # the worker's own, built by _start
_cache: AnswerCache | None = None
#: The worker process's one event loop, kept from page to page: the shared store's asyncio
#: connections belong to the loop that opened them.
_loop: asyncio.AbstractEventLoop | None = None


def runs_in_worker(config: ChainConfig) -> bool:
    """Whether a job with this chain is answered in the worker (the heuristic answers every
    item, so no item can fail there)."""
    return "heuristic" in config.chain and set(config.chain) <= CPU_LINKS


class LabelWorker:
    """One worker process answering pages of items; started on first use."""

    def __init__(self, cache_dir: Path, memory_entries: int, store: str | None = None) -> None:
        self.cache_dir, self.memory_entries = Path(cache_dir), memory_entries
        self.store = store  # ORACLE_STORE: the worker's answers go to the shared store too
        self._pool: ProcessPoolExecutor | None = None

    def _executor(self) -> ProcessPoolExecutor:
        if self._pool is None:
            self._pool = ProcessPoolExecutor(
                max_workers=1,
                mp_context=multiprocessing.get_context("spawn"),
                initializer=_start,
                initargs=(str(self.cache_dir), self.memory_entries, self.store),
            )
        return self._pool

    async def _call(self, fn: Callable[..., T], *args: Any) -> T:
        """``fn(*args)`` in the worker. A worker that died (killed, out of memory) fails that
        call, with the reason; the next call starts a new one."""
        pool = self._executor()
        try:
            return await asyncio.get_running_loop().run_in_executor(pool, fn, *args)
        except BrokenProcessPool as exc:
            if self._pool is pool:
                self._pool = None
                pool.shutdown(wait=False, cancel_futures=True)
            raise BackendUnavailable(f"the label worker process died: {exc}") from exc

    async def answer(self, config: ChainConfig, rows: list[tuple[int, str]]) -> list[Row]:
        """Answer ``rows`` (index, observation JSON) with ``config``'s links."""
        return await self._call(_answer_page, config.chain, rows)

    async def parse(self, body: bytes) -> ParsedLabel:
        """A ``POST /label`` body validated in the worker (by the routes' own rules; its
        refusals raise here as they would in the service)."""
        return await self._call(parse_label, body)

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=False, cancel_futures=True)
            self._pool = None


def _start(cache_dir: str, memory_entries: int, store: str | None = None) -> None:
    """The worker process's chain: the cache and the heuristic; every other link passes. It
    runs at a lower CPU priority: where cores are short, the hot routes come first."""
    global _chain, _cache, _loop
    if hasattr(os, "nice"):
        os.nice(NICENESS)
    threading.Thread(target=_end_with_the_service, name="service-watch", daemon=True).start()
    shared = None
    if store is not None:
        from oracle_service.cache.redis import SharedAnswers
        from oracle_service.store.connection import RedisStore

        shared = SharedAnswers(RedisStore(store))
    _cache = cache = AnswerCache(Path(cache_dir), memory_entries=memory_entries, shared=shared)
    links: dict[str, Link] = {
        name: UnavailableLink(name, "not run in a label worker") for name in LINK_NAMES
    }
    links["cache"], links["heuristic"] = CacheLink(cache), HeuristicLink()
    _chain = AnswerChain(links, ChainConfig(("cache", "heuristic")), Metrics(), cache=cache)
    _loop = asyncio.new_event_loop()


def _end_with_the_service() -> None:
    """Exit as soon as the service's process is gone, however it ended (SIGKILL included):
    nothing else would tell a worker waiting for its next page."""
    parent = multiprocessing.parent_process()
    if parent is not None:
        multiprocessing.connection.wait([parent.sentinel])
        os._exit(0)


def _answer_page(chain: tuple[str, ...], rows: list[tuple[int, str]]) -> list[Row]:
    if _chain is None or _cache is None or _loop is None:  # pragma: no cover - never
        raise RuntimeError("label worker not started")
    observations = [Observation.model_validate_json(raw) for _, raw in rows]
    answering, cache = _chain, _cache

    async def page() -> list[Recommendation]:
        # The page's answers reach the cache in one short transaction, after they are computed
        # and before its results go back: an item the job records as done is in the cache.
        async with cache.batched():
            return await answering.recommend_many(observations, ChainConfig(chain))

    recs = _loop.run_until_complete(page())
    return [(idx, r.action, r.label, r.source) for (idx, _), r in zip(rows, recs, strict=True)]
