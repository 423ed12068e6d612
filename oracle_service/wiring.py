"""Which label job runner and teacher queue the service builds: the embedded ones (SQLite in
``ORACLE_CACHE_DIR``, the queue in memory) or, with ``ORACLE_STORE=redis://...``, the ones
shared by every replica on that Redis (:mod:`oracle_service.jobs.leases`,
:mod:`oracle_service.teacher.redis`) over the replica's one
:class:`~oracle_service.store.connection.RedisStore` (``shared.store``, from
:func:`~oracle_service.replicas.open_shared`): one replica id, one connection policy. Called
from the app's lifespan."""

from __future__ import annotations

from typing import TYPE_CHECKING

from oracle_service.jobs import JobRunner, SqliteJobStore
from oracle_service.label_worker import LabelWorker
from oracle_service.teacher import LocalTeacherQueue, Store, TeacherQueue
from oracle_service.teacher.protocol import BudgetReader

if TYPE_CHECKING:
    from oracle_service.backends.base import Link
    from oracle_service.chain import AnswerChain
    from oracle_service.metrics import Metrics
    from oracle_service.replicas import Shared
    from oracle_service.settings import Settings

ASK_TTL_MARGIN_S = 30.0  # [s] beyond the longest an ask can take, before its in-flight entry ends


def job_runner(settings: Settings, chain: AnswerChain, shared: Shared | None = None) -> JobRunner:
    """The label jobs' runner: over ``jobs.sqlite3`` in the cache directory, or over Redis
    (``shared``: what :func:`~oracle_service.replicas.open_shared` gave; None: the files)."""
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
