"""The service's composition root: what the app builds at start, and from which settings.

:func:`lifespan` builds everything a request needs and keeps it on ``app.state`` (routes reach
it through :mod:`oracle_service.http.deps`): the links (:func:`build_links`), the budget
ledger (:func:`open_ledger`), the answer chain, the teacher's queue (:func:`teacher_queue`),
the label jobs (:func:`job_runner`) and the chain configuration. For each store it picks the
embedded implementation (files in ``ORACLE_CACHE_DIR``, or memory) or, with
``ORACLE_STORE=redis://...``, the one shared by every replica (:func:`open_shared`).

What a replica shares (:class:`Shared`) stands in for the embedded twins: the answers under
the :class:`~oracle_service.links.cache.AnswerCache`, the
:class:`~oracle_service.budget.redis.RedisBudgetLedger` for the SQLite ledger, the
:class:`~oracle_service.store.flight.Flights` beside each LLM link's own single-flight, the
:class:`~oracle_service.chain_config.redis.SharedChain` behind ``PUT /backend``, and the label
jobs and the teacher's queue on the same :attr:`Shared.store`: one replica id, one connection
policy, one breaker. Nothing here talks to Redis at once: a replica starts while Redis is away,
and each part works as soon as Redis answers.
"""

from __future__ import annotations

import asyncio
import gc
import logging
from collections.abc import AsyncIterator, Callable
from contextlib import AbstractAsyncContextManager, asynccontextmanager
from dataclasses import dataclass
from typing import Any

from fastapi import FastAPI
from pydantic import SecretStr

from oracle_service.budget import BudgetLedger, Ledger
from oracle_service.budget.pricing import DEFAULT_PRICES, parse_prices, price_for
from oracle_service.budget.redis import RedisBudgetLedger
from oracle_service.cache import AnswerCache
from oracle_service.cache.redis import SharedAnswers
from oracle_service.chain_config import ChainConfigStore, LocalChainConfig
from oracle_service.chain_config.redis import SharedChain
from oracle_service.distill import DistillationLog
from oracle_service.domain.chain import AnswerChain, ChainConfig
from oracle_service.errors import ModelRefused
from oracle_service.http.history import RateHistory
from oracle_service.jobs import JobRunner, SqliteJobStore
from oracle_service.jobs.worker import LabelWorker
from oracle_service.links.base import Link
from oracle_service.links.cache import CacheLink
from oracle_service.links.claude import ClaudeLink
from oracle_service.links.heuristic import HeuristicLink
from oracle_service.links.llm import LLMLink, LLMOptions
from oracle_service.links.openai_compat import OpenAICompatLink
from oracle_service.links.structured import model_id
from oracle_service.links.surrogate import SurrogateLink, import_libraries
from oracle_service.links.unavailable import UnavailableLink
from oracle_service.metrics import Metrics
from oracle_service.settings import Settings
from oracle_service.storage import without_paths
from oracle_service.store.connection import RedisStore
from oracle_service.store.flight import Flights
from oracle_service.teacher import LocalTeacherQueue, Store, TeacherQueue
from oracle_service.teacher.protocol import BudgetReader

log = logging.getLogger(__name__)


def lifespan(
    settings: Settings, metrics: Metrics
) -> Callable[[FastAPI], AbstractAsyncContextManager[None]]:
    """The app's lifespan: everything built at start, on ``app.state``, and closed at the end."""

    @asynccontextmanager
    async def _run(app: FastAPI) -> AsyncIterator[None]:
        shared = app.state.shared = open_shared(settings)
        cache = AnswerCache(
            settings.cache_dir,
            memory_entries=settings.memory_cache_entries,
            shared=shared.answers if shared is not None else None,
        )
        ledger, ledger_error = open_ledger(settings, shared)
        distill = DistillationLog(settings.cache_dir) if ledger is not None else None
        app.state.ledger, app.state.ledger_error = ledger, ledger_error
        flights = shared.flights if shared is not None else None
        links = build_links(settings, cache, ledger, ledger_error, distill, flights)
        config = ChainConfig(
            chain=tuple(settings.initial_chain),
            surrogate_min_confidence=settings.surrogate_min_confidence,
            mode=settings.chain_mode,
        )
        # The SDKs of the configured LLM links, imported off the loop before anything can ask.
        llms = [link for link in links.values() if isinstance(link, LLMLink)]
        await asyncio.gather(*(link.warm() for link in llms))
        chain = AnswerChain(links, config, metrics, cache=cache if cache.available else None)
        chain.queue = teacher_queue(  # shared in Redis with ORACLE_STORE
            settings,
            links,
            metrics,
            chain.store_teacher_answer,
            budget=ledger.state if ledger is not None else None,
            shared=shared,
        )
        teacher_worker = asyncio.create_task(chain.queue.run(), name="teacher-queue")
        app.state.chain = chain
        # With a shared store, PUT /backend on any replica reaches this one.
        chain_config: ChainConfigStore = (
            shared.chain_config(chain) if shared is not None else LocalChainConfig(chain)
        )
        app.state.chain_config = chain_config
        await chain_config.start()
        app.state.jobs = None
        # The embedded jobs live in the cache directory; with a store nothing in them needs it.
        if shared is not None or cache.available:
            try:
                app.state.jobs = job_runner(settings, chain, shared)
            except Exception as exc:
                log.error("label jobs are off: %s", exc)
            else:
                await app.state.jobs.resume()
        for name in config.chain:
            status = links[name].status()
            log.info(
                "link %-9s %s: %s",
                name,
                "ready" if status.available else "UNAVAILABLE",
                status.detail,
            )
        # The dashboard's charts: the counters sampled by one task, nothing per request.
        history = app.state.history = RateHistory(
            metrics,
            settings.history_every_s,
            budget=ledger.state if ledger is not None else None,
            queue=chain.queue.view,
        )
        history_task = asyncio.create_task(history.run(), name="rate-history")
        # Everything built so far lives as long as the service: keep it out of the garbage
        # collector's full passes, which otherwise walk it again and again under load.
        gc.collect()
        gc.freeze()
        try:
            yield
        finally:
            history_task.cancel()
            await asyncio.gather(history_task, return_exceptions=True)
            if app.state.jobs is not None:
                await app.state.jobs.aclose()
            teacher_worker.cancel()  # what still waits is lost (documented); asks in flight
            await asyncio.gather(teacher_worker, return_exceptions=True)  # settle as maybe billed
            await chain.queue.aclose()
            await chain_config.aclose()
            await chain.aclose()
            if ledger is not None:
                await ledger.aclose()
            if shared is not None:
                await shared.aclose()

    return _run


def build_links(
    settings: Settings,
    cache: AnswerCache,
    ledger: Ledger | None = None,
    ledger_error: str | None = None,
    distill: DistillationLog | None = None,
    flights: Flights | None = None,
) -> dict[str, Link]:
    """One link object per known name; those that cannot work say why in their status."""
    links: dict[str, Link] = {
        "cache": CacheLink(cache),
        "surrogate": _surrogate(settings),
        "heuristic": HeuristicLink(),
    }
    if ledger is None:  # no ledger, no LLM: the budget is a promise
        why = f"no budget ledger ({ledger_error or 'not opened'}); LLM calls are off"
        links["claude"] = UnavailableLink("claude", why, model=f"claude:{settings.claude_model}")
        openai_model = model_id(settings.openai_model, settings.llm_structured)
        links["openai"] = UnavailableLink("openai", why, model=openai_model)
        return links
    overrides = parse_prices(settings.prices)
    limiter = asyncio.Semaphore(settings.llm_concurrency)  # shared by both LLM links
    options = LLMOptions(
        max_tokens=settings.llm_max_tokens,
        timeout=settings.llm_timeout,
        retries=settings.llm_retries,
    )
    common: dict[str, Any] = {
        "ledger": ledger,
        "limiter": limiter,
        "options": options,
        "distill": distill,
        "flights": flights,
    }
    links["claude"] = ClaudeLink(
        api_key=_secret(settings.anthropic_api_key),
        base_url=settings.anthropic_base_url,
        model_name=settings.claude_model,
        price=price_for(settings.claude_model, overrides, default=DEFAULT_PRICES["claude"]),
        **common,
    )
    links["openai"] = OpenAICompatLink(
        api_key=_secret(settings.openai_api_key),
        base_url=settings.openai_base_url,
        model_name=settings.openai_model,
        price=price_for(settings.openai_model, overrides),
        structured=settings.llm_structured,
        **common,
    )
    return links


def _surrogate(settings: Settings) -> SurrogateLink:
    """The surrogate link, with ``ORACLE_SURROGATE_PATH`` loaded when set. A file it refuses
    is logged and leaves the link unavailable (the rest of the chain still answers)."""
    link = SurrogateLink(max_unpacked_bytes=round(settings.surrogate_max_unpacked_mb * 1e6))
    if "surrogate" in settings.initial_chain:
        import_libraries()  # at start, before any request: not later beside a busy loop
    if settings.surrogate_path is not None:
        try:
            link.load(settings.surrogate_path)
        except ModelRefused:
            pass  # logged by the link; its status says why
    return link


def _secret(value: SecretStr | None) -> str | None:
    return value.get_secret_value() if value is not None else None


def open_ledger(
    settings: Settings, shared: Shared | None = None
) -> tuple[Ledger | None, str | None]:
    where = shared.store.where if shared is not None else "the cache directory"
    try:
        if shared is not None:
            return shared.ledger(settings), None
        ledger = BudgetLedger(
            settings.cache_dir, limit_usd=settings.budget_usd, limit_calls=settings.budget_calls
        )
    except Exception as exc:
        # Shown by the LLM links' status (GET /ready, /backend): no path; the log has it.
        error = f"budget ledger in {where} unusable: {type(exc).__name__}: {without_paths(exc)}"
        log.error("budget ledger in %s unusable: %r; LLM links are off", settings.cache_dir, exc)
        return None, error
    return ledger, None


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


ASK_TTL_MARGIN_S = 30.0  # [s] beyond the longest an ask can take, before its in-flight entry ends


def job_runner(settings: Settings, chain: AnswerChain, shared: Shared | None = None) -> JobRunner:
    """The label jobs' runner: over ``jobs.sqlite3`` in the cache directory, or over Redis
    (``shared``: what :func:`open_shared` gave; None: the files)."""
    worker = LabelWorker(settings.cache_dir, settings.memory_cache_entries, settings.store)
    poll = settings.batch_poll_seconds
    if shared is None:
        return JobRunner(
            SqliteJobStore(settings.cache_dir),
            chain,
            settings.label_concurrency,
            batch_poll_interval=poll,
            worker=worker,
        )
    from oracle_service.jobs.leases import LeasedJobs
    from oracle_service.jobs.redis import RedisJobStore

    store = RedisJobStore(shared.store)
    return JobRunner(
        store,
        chain,
        settings.label_concurrency,
        batch_poll_interval=poll,
        worker=worker,
        schedule=LeasedJobs(store, lease_s=settings.job_lease_s),
    )


def teacher_queue(
    settings: Settings,
    links: dict[str, Link],
    metrics: Metrics,
    store: Store | None,
    budget: BudgetReader | None,
    shared: Shared | None = None,
) -> TeacherQueue:
    """The asynchronous teacher's queue: in this process's memory, or shared in Redis."""
    capacity, concurrency = settings.async_queue_size, settings.llm_concurrency
    pace, window_s = settings.async_calls_per_window, settings.async_window_s
    if shared is None:
        return LocalTeacherQueue(
            links,
            metrics,
            store,
            capacity=capacity,
            concurrency=concurrency,
            calls_per_window=pace,
            window_s=window_s,
            budget=budget,
        )
    from oracle_service.teacher.redis import SharedTeacherQueue

    # An ask holds its in-flight entry (which keeps its prompt from being queued again) at most
    # as long as the link can take: every try timing out, plus a margin for the backoff.
    ask_ttl = settings.llm_timeout * (settings.llm_retries + 1) + ASK_TTL_MARGIN_S
    return SharedTeacherQueue(
        links,
        metrics,
        store,
        redis_store=shared.store,
        ask_ttl_s=ask_ttl,
        capacity=capacity,
        concurrency=concurrency,
        calls_per_window=pace,
        window_s=window_s,
        budget=budget,
    )
