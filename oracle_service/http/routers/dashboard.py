"""``GET /dashboard``: a live page of the budget, the answers and the jobs, and the JSON routes
it reads that no other router has: ``GET /stats``, ``GET /stats/history``, ``GET /label`` and
``GET /backend/swaps``.

The page (``oracle_service/static``: HTML, a script, a style sheet) is served as it is, with no
build step, and loads nothing from elsewhere (its Content-Security-Policy says so to the
browser). It needs no key, and holds none: its script reads the JSON routes, which need
``X-API-Key`` like every route, and asks for the key when one answers 401 (kept in the tab's
``sessionStorage``). Every figure is read when the page polls, from counters that exist anyway,
or from the samples of them that one task takes (:mod:`oracle_service.http.history`): nothing here
adds work to an answer.
"""

from __future__ import annotations

import os
import socket
import time
from functools import cache
from importlib.resources import files
from typing import Annotated, Any

from fastapi import Query, Request, Response

from oracle_service import __version__
from oracle_service.contract.dashboard import (
    CacheCounts,
    LabelJob,
    LabelJobs,
    QueueCounts,
    SourceCounts,
    Stats,
    StatsHistory,
    SurrogateSwap,
    SurrogateSwaps,
)
from oracle_service.contract.schemas import ErrorDetail
from oracle_service.errors import BackendUnavailable
from oracle_service.http.deps import ChainDep, HistoryDep, JobsDep, MetricsDep, SettingsDep
from oracle_service.http.routers._route import oracle_router
from oracle_service.metrics import Metrics

router = oracle_router("dashboard")
#: The page and its files: no key (they hold no secret and no figure).
open_router = oracle_router("dashboard", open=True)

_STARTED = time.time()  # [s since the epoch] this process loaded the service
_HOST_PID = f"{socket.gethostname()}-{os.getpid()}"
#: The page's files, by the name it loads them under (``/dashboard/<name>``), and their type.
ASSETS = {
    "dashboard.js": "text/javascript; charset=utf-8",
    "dashboard.css": "text/css; charset=utf-8",
}
#: Only the oracle's own URLs, for anything the page loads or asks.
_POLICY = (
    "default-src 'none'; script-src 'self'; style-src 'self'; img-src 'self' data:; "
    "connect-src 'self'; base-uri 'none'; form-action 'none'; frame-ancestors 'none'"
)


@cache
def _file(name: str) -> bytes:
    return files("oracle_service").joinpath("static", name).read_bytes()


def _serve(name: str, media_type: str) -> Response:
    return Response(
        _file(name),
        media_type=media_type,
        headers={
            "Cache-Control": "no-cache",
            "Content-Security-Policy": _POLICY,
            "X-Content-Type-Options": "nosniff",
        },
    )


@open_router.get(
    "/dashboard",
    response_class=Response,
    responses={200: {"content": {"text/html": {}}, "description": "the page"}},
)
async def dashboard(request: Request) -> Response:
    """The live page: budget, answers by source, the teacher's queue, label jobs, the served
    surrogate, a link to TensorBoard. Needs no key; its script asks for one when a route
    answers 401."""
    return _serve("dashboard.html", "text/html; charset=utf-8")


@open_router.get("/dashboard/", include_in_schema=False)
async def dashboard_slash(request: Request) -> Response:
    """``/dashboard/`` → the page, by a relative redirect (``../dashboard``): the browser keeps
    whatever prefix, host and port a proxy in front serves it under, and the page's relative
    URLs then resolve as at ``/dashboard``. Needs no key, as the page."""
    return Response(status_code=307, headers={"Location": "../dashboard"})


def _asset(name: str) -> Any:
    async def asset(request: Request) -> Response:
        return _serve(name, ASSETS[name])

    asset.__name__ = f"dashboard_{name.replace('.', '_')}"
    return asset


for _name in ASSETS:
    open_router.add_api_route(f"/dashboard/{_name}", _asset(_name), include_in_schema=False)


def replica_of(request: Request) -> str:
    """This process's name: its replica id in the shared store, else host-pid."""
    shared = getattr(request.app.state, "shared", None)
    return shared.store.replica if shared is not None else _HOST_PID


def _by(samples: list[tuple[dict[str, str], float]], *labels: str) -> dict[str, Any]:
    """Counts nested by ``labels`` (``route`` then ``status``, ...)."""
    out: dict[str, Any] = {}
    for values, count in samples:
        node = out
        for name in labels[:-1]:
            node = node.setdefault(values[name], {})
        node[values[labels[-1]]] = node.get(values[labels[-1]], 0) + int(count)
    return out


def stats(request: Request, metrics: Metrics, tensorboard_url: str | None) -> Stats:
    s = metrics.samples()
    answers: dict[str, dict[str, Any]] = {}
    for labels, count in s.get("oracle_answers_total", []):
        row = answers.setdefault(labels["source"], {"answered": 0, "fallback": 0})
        row["answered"] += int(count)
        if labels["fallback"] == "true":
            row["fallback"] += int(count)
    deferred = _by(s.get("oracle_deferred_answers_total", []), "source")
    latency = {labels["source"]: v for labels, v in s.get("oracle_answer_latency_seconds_sum", [])}
    lookups = _by(s.get("oracle_cache_lookups_total", []), "result")
    hits, misses = lookups.get("hit", 0), lookups.get("miss", 0)
    (_, depth), *_ = s.get("oracle_teacher_queue_depth", [({}, 0.0)])
    (_, in_window), *_ = s.get("oracle_teacher_queue_calls_in_window", [({}, 0.0)])
    (_, swaps), *_ = s.get("oracle_chain_swaps_total", [({}, 0.0)])
    return Stats(
        replica=replica_of(request),
        version=__version__,
        started=_STARTED,
        now=time.time(),
        answers={
            source: SourceCounts(
                **row, deferred=deferred.get(source, 0), latency_sum_s=latency.get(source, 0.0)
            )
            for source, row in sorted(answers.items())
        },
        cache=CacheCounts(
            hits=hits, misses=misses, hit_ratio=hits / (hits + misses) if hits + misses else 0.0
        ),
        passes=_by(s.get("oracle_link_passes_total", []), "link", "reason"),
        requests=_by(s.get("oracle_http_requests_total", []), "route", "status"),
        chain_swaps=int(swaps),
        teacher_queue=QueueCounts(
            depth=int(depth),
            offers=_by(s.get("oracle_teacher_queue_offers_total", []), "event"),
            asks=_by(s.get("oracle_teacher_queue_asks_total", []), "result"),
            calls_in_window=int(in_window),
        ),
        tensorboard_url=tensorboard_url,
    )


@router.get("/stats", response_model=Stats)
async def get_stats(request: Request, metrics: MetricsDep, settings: SettingsDep) -> Stats:
    """The counters of ``GET /metrics`` as JSON, for the process that answered (named by
    ``replica``): answers by source with their fallbacks and stand-ins, cache lookups, passes,
    requests, the teacher queue's offers and asks; and the TensorBoard URL to link to."""
    return stats(request, metrics, settings.tensorboard_url)


@router.get("/stats/history", response_model=StatsHistory)
async def get_history(request: Request, history: HistoryDep) -> StatsHistory:
    """The counters of ``GET /stats`` and the budget's totals sampled every
    ``ORACLE_HISTORY_EVERY_S`` seconds (10 s) by the process that answered (``replica``), oldest
    first, over the last 360 samples: the dashboard draws its charts from them when it opens."""
    return StatsHistory(
        replica=replica_of(request),
        every_s=history.every_s,
        keep=history.keep,
        samples=history.samples,
    )


@router.get(
    "/label",
    response_model=LabelJobs,
    responses={
        503: {
            "description": "no label jobs (no usable cache directory), or the store is away",
            "model": ErrorDetail,
        }
    },
)
async def list_jobs(
    runner: JobsDep,
    limit: Annotated[int, Query(ge=1, le=200, description="jobs created last to list")] = 20,
) -> LabelJobs:
    """The label jobs created last, newest first, with every job still running, and their
    progress (with ORACLE_STORE: every replica's, from the store)."""
    try:
        ids = await runner.store.recent(limit)
    except runner.retry_later as exc:  # a shared store that does not answer
        raise BackendUnavailable(f"the label job store does not answer: {exc}") from exc
    jobs = []
    for job_id in ids:
        status = await runner.status(job_id)
        if status is not None:
            jobs.append(
                LabelJob(
                    job_id=status.job_id,
                    state=status.state,  # type: ignore[arg-type]
                    done=status.done,
                    total=status.total,
                    failed=status.failed,
                    backend=status.backend,
                    mode=status.mode,
                    error=status.error,
                    created=status.created,
                    finished=status.finished,
                )
            )
    jobs.sort(key=lambda job: job.created, reverse=True)
    return LabelJobs(jobs=jobs, running=sum(job.state == "running" for job in jobs))


@router.get("/backend/swaps", response_model=SurrogateSwaps)
async def surrogate_swaps(request: Request, chain: ChainDep) -> SurrogateSwaps:
    """The models the surrogate link of the process that answered (``replica``) served, newest
    first, each with the held-out scores and threshold its file carries."""
    link = chain.links.get("surrogate")
    swaps = list(getattr(link, "swaps", ()))
    current = getattr(link, "current", None)
    return SurrogateSwaps(
        replica=replica_of(request),
        serving=current.model_id if current is not None else None,
        swaps=[SurrogateSwap(**swap) for swap in reversed(swaps)],
    )
