"""``GET /health`` (liveness), ``GET /ready`` (readiness) and ``GET /metrics`` (Prometheus)."""

from __future__ import annotations

from fastapi import Request, Response
from fastapi.responses import JSONResponse
from prometheus_client import CONTENT_TYPE_LATEST

from oracle_service import __version__
from oracle_service.contract.schemas import Health, Ready
from oracle_service.http.deps import ChainDep, MetricsDep
from oracle_service.http.routers._route import oracle_router

router = oracle_router("health")
#: The routes that answer without the API key.
open_router = oracle_router("health", open=True)


@open_router.get("/health", response_model=Health)
async def health() -> Health:
    """Liveness: the process answers. Needs no key."""
    return Health(version=__version__)


@router.get(
    "/ready",
    response_model=Ready,
    responses={503: {"model": Ready, "description": "no link of the chain can answer"}},
)
async def ready(request: Request, chain: ChainDep) -> Response:
    """Readiness: the links are loaded and at least one link of the chain can answer. With a
    shared store, ``store`` says whether it answers and takes writes (a replica on a store that
    refuses them is ready, degraded: it answers without them)."""
    links = {name: link.status() for name, link in chain.links.items()}
    names = list(chain.config.chain)
    is_ready = any(links[name].available for name in names)
    shared = getattr(request.app.state, "shared", None)
    store = shared.store.state if shared is not None else None
    body = Ready(ready=is_ready, chain=names, links=links, store=store)
    return JSONResponse(body.model_dump(), status_code=200 if is_ready else 503)


@router.get("/metrics", response_class=Response)
async def metrics(metrics: MetricsDep) -> Response:
    """Prometheus text: requests by route, answers by source, latency, cache hit ratio."""
    return Response(metrics.render(), media_type=CONTENT_TYPE_LATEST)
