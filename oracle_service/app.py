"""The HTTP application: ``create_app(settings) -> FastAPI``.

Heavy resources (the cache, the links and their clients) are created in the lifespan and kept
on ``app.state``; routes reach them through :mod:`oracle_service.deps`. The domain errors that
reach HTTP (the tree of :mod:`oracle_service.errors`) are mapped to status codes here; a route
answers its own 404 and 409 for a job, and 422 for a model file it refuses.
"""

from __future__ import annotations

import asyncio
import gc
import json
import logging
import math
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from typing import Any

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from pydantic import SecretStr

from oracle_service import __version__, wiring
from oracle_service.backends.base import Link
from oracle_service.backends.cache import CacheLink
from oracle_service.backends.claude import ClaudeLink
from oracle_service.backends.heuristic import HeuristicLink
from oracle_service.backends.llm import LLMLink, LLMOptions
from oracle_service.backends.openai_compat import OpenAICompatLink
from oracle_service.backends.structured import model_id
from oracle_service.backends.surrogate import SurrogateLink, import_libraries
from oracle_service.backends.unavailable import UnavailableLink
from oracle_service.budget import BudgetLedger, Ledger
from oracle_service.budget.pricing import DEFAULT_PRICES, parse_prices, price_for
from oracle_service.cache import AnswerCache
from oracle_service.chain import AnswerChain, ChainConfig
from oracle_service.chain_config import ChainConfigStore, LocalChainConfig
from oracle_service.distill import DistillationLog
from oracle_service.docs import add_docs
from oracle_service.errors import (
    BackendUnavailable,
    BatchTooLarge,
    BodyNotUTF8,
    BodyTooLarge,
    ConfigError,
    ModelRefused,
    StorageFull,
    StoreUnavailable,
)
from oracle_service.metrics import Metrics
from oracle_service.middleware import ServiceMiddleware
from oracle_service.replicas import Shared, open_shared
from oracle_service.routers import backend, budget, dashboard, health, label, prompt, recommend
from oracle_service.settings import Settings, get_settings
from oracle_service.storage import without_paths
from oracle_service.store.flight import Flights

log = logging.getLogger(__name__)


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


def create_app(settings: Settings | None = None) -> FastAPI:
    """The oracle service. ``settings`` defaults to :func:`get_settings` (the environment)."""
    settings = settings or get_settings()
    metrics = Metrics()

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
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
        chain.queue = wiring.teacher_queue(  # shared in Redis with ORACLE_STORE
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
                app.state.jobs = wiring.job_runner(settings, chain, shared)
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
        # Everything built so far lives as long as the service: keep it out of the garbage
        # collector's full passes, which otherwise walk it again and again under load.
        gc.collect()
        gc.freeze()
        try:
            yield
        finally:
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

    app = FastAPI(
        title="Reward oracle",
        version=__version__,
        summary="highway-env observations → the action a careful human driver would take",
        lifespan=lifespan,
        docs_url=None,  # served with their files by the oracle itself (oracle_service.docs)
        redoc_url=None,
        # FastAPI's own OpenTelemetry hooks look up their providers on every request.
        telemetry=None
        if settings.telemetry
        else {"tracing": False, "metrics": False, "logs": False},
    )
    app.state.settings = settings
    app.state.metrics = metrics
    # One flat list of routes, ours first, so that matching a hot route tries nothing before it
    # (``include_router`` would put each router behind a layer that every request walks).
    app.router.routes[0:0] = (
        [
            route
            for module in (recommend, prompt, label, backend, budget)
            for route in module.router.routes
        ]
        + health.router.routes
        + health.open_router.routes
        + dashboard.router.routes
        + dashboard.open_router.routes
    )
    _keys_required_together(app)
    add_docs(app)
    app.add_middleware(
        ServiceMiddleware,
        max_body_bytes=settings.max_body_bytes,
        metrics=metrics,
        routes=app.router.routes,
        api_key=settings.api_key.get_secret_value() if settings.api_key else None,
        body_timeout=settings.body_timeout,
    )

    @app.exception_handler(BackendUnavailable)
    async def _unavailable(request: Request, exc: BackendUnavailable) -> JSONResponse:
        return JSONResponse(
            {"detail": str(exc)},
            status_code=503,
            headers={"Retry-After": str(max(1, round(exc.retry_after)))},
        )

    @app.exception_handler(RequestValidationError)
    async def _invalid(request: Request, exc: RequestValidationError) -> JSONResponse:
        return JSONResponse({"detail": _json_safe(exc.errors())}, status_code=422)

    @app.exception_handler(BatchTooLarge)
    async def _too_large(request: Request, exc: BatchTooLarge) -> JSONResponse:
        return JSONResponse({"detail": str(exc)}, status_code=413)

    @app.exception_handler(BodyTooLarge)
    async def _body_too_large(request: Request, exc: BodyTooLarge) -> JSONResponse:
        # The rest of the body is never read: the connection cannot be reused.
        return JSONResponse({"detail": str(exc)}, status_code=413, headers={"Connection": "close"})

    @app.exception_handler(BodyNotUTF8)
    async def _not_utf8(request: Request, exc: BodyNotUTF8) -> JSONResponse:
        return JSONResponse({"detail": str(exc)}, status_code=400)

    @app.exception_handler(StorageFull)
    async def _full(request: Request, exc: StorageFull) -> JSONResponse:
        return JSONResponse({"detail": str(exc)}, status_code=507)

    @app.exception_handler(StoreUnavailable)
    async def _store(request: Request, exc: StoreUnavailable) -> JSONResponse:
        return JSONResponse({"detail": str(exc)}, status_code=503, headers={"Retry-After": "1"})

    @app.exception_handler(ConfigError)
    async def _config(request: Request, exc: ConfigError) -> JSONResponse:
        return JSONResponse({"detail": str(exc)}, status_code=422)

    return app


_MAX_ECHO = 300  # [chars] of a bad input echoed back in a 422


def _json_safe(value: Any) -> Any:
    """Validation errors echo the bad input; NaN/inf are not JSON, and a huge echo helps no one."""
    if isinstance(value, float):
        return value if math.isfinite(value) else repr(value)
    if isinstance(value, dict):
        out = {str(k): _json_safe(v) for k, v in value.items() if k != "url"}
        if "input" in out:
            text = json.dumps(out["input"], default=str)  # ASCII: surrogates are escaped
            if len(text) > _MAX_ECHO:
                out["input"] = text[:_MAX_ECHO] + "…"
        return out
    if isinstance(value, list | tuple):
        return [_json_safe(v) for v in value]
    if isinstance(value, str):
        # A lone surrogate ("\ud800" decoded by a lenient parser) cannot be encoded as UTF-8.
        return value if value.isascii() else value.encode("utf-8", "backslashreplace").decode()
    if isinstance(value, int | bool) or value is None:
        return value
    return _json_safe(str(value))


def _keys_required_together(app: FastAPI) -> None:
    """FastAPI writes an operation's security dependencies as alternatives (a list of one-key
    requirements); every key this service declares on a route is required, so the schema says
    so with one requirement naming them all (the admin routes need X-API-Key and X-Admin-Key)."""
    default_openapi = app.openapi

    def openapi() -> dict[str, Any]:
        if app.openapi_schema is None:
            schema = default_openapi()
            for operations in schema.get("paths", {}).values():
                for operation in operations.values():
                    alternatives = operation.get("security", [])
                    if len(alternatives) > 1:
                        merged = {name: s for r in alternatives for name, s in r.items()}
                        operation["security"] = [merged]
        return app.openapi_schema  # type: ignore[return-value]

    app.openapi = openapi  # type: ignore[method-assign]


def _uvicorn_factory() -> Any:
    """``uvicorn oracle_service.app:_uvicorn_factory --factory``."""
    return create_app()
