"""The HTTP application: ``create_app(settings) -> FastAPI``.

Heavy resources (the cache, the links and their clients) are created in the lifespan
(:mod:`oracle_service.http.composition`, the composition root) and kept on ``app.state``;
routes reach them through :mod:`oracle_service.http.deps`. The domain errors that
reach HTTP (the tree of :mod:`oracle_service.errors`) are mapped to status codes here; a route
answers its own 404 and 409 for a job, and 422 for a model file it refuses.
"""

from __future__ import annotations

import json
import math
from typing import Any

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse

from oracle_service import __version__
from oracle_service.errors import (
    BackendUnavailable,
    BatchTooLarge,
    BodyNotUTF8,
    BodyTooLarge,
    ConfigError,
    StorageFull,
    StoreUnavailable,
)
from oracle_service.http.composition import lifespan
from oracle_service.http.docs import add_docs
from oracle_service.http.middleware import ServiceMiddleware
from oracle_service.http.routers import backend, budget, dashboard, health, label, prompt, recommend
from oracle_service.metrics import Metrics
from oracle_service.settings import Settings, get_settings


def create_app(settings: Settings | None = None) -> FastAPI:
    """The oracle service. ``settings`` defaults to :func:`get_settings` (the environment)."""
    settings = settings or get_settings()
    metrics = Metrics()

    app = FastAPI(
        title="Reward oracle",
        version=__version__,
        summary="highway-env observations → the action a careful human driver would take",
        lifespan=lifespan(settings, metrics),
        docs_url=None,  # served with their files by the oracle itself (oracle_service.http.docs)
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
    """``uvicorn oracle_service.http.app:_uvicorn_factory --factory``."""
    return create_app()
