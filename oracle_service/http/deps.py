"""FastAPI dependencies: every piece of app state a route reads, and the two keys.

Each state dependency reads what the lifespan put on ``app.state``; one that a broken cache
directory left missing answers 503 saying why. ``X-API-Key`` is checked by
:mod:`oracle_service.http.middleware` (cheaply, before routing); :data:`api_key_header` declares it
on the routes that need it, which is what the OpenAPI schema and the middleware read.
"""

from __future__ import annotations

import secrets
from typing import Annotated

from fastapi import Depends, HTTPException, Request, status
from fastapi.security import APIKeyHeader

from oracle_service.budget import Ledger
from oracle_service.chain_config import ChainConfigStore
from oracle_service.domain.chain import AnswerChain
from oracle_service.http.history import RateHistory
from oracle_service.jobs import JobRunner
from oracle_service.metrics import Metrics
from oracle_service.settings import Settings

#: The API key scheme. As a dependency it only declares the key (``auto_error=False``: it
#: returns the header and checks nothing); the middleware has checked it before routing.
api_key_header = APIKeyHeader(name="X-API-Key", auto_error=False, scheme_name="ApiKey")
ApiKey = Depends(api_key_header)


async def app_settings(request: Request) -> Settings:
    """The settings the app was created with (tests override this dependency or pass their own
    ``Settings`` to ``create_app``)."""
    return request.app.state.settings


# Every dependency here is ``async def``: a plain ``def`` would run in the thread pool, which
# costs more than the whole cached answer.
SettingsDep = Annotated[Settings, Depends(app_settings)]

_admin_key_header = APIKeyHeader(name="X-Admin-Key", auto_error=False, scheme_name="AdminKey")


def _same(given: str, expected: str) -> bool:
    return secrets.compare_digest(given.encode(), expected.encode())


async def require_admin_key(
    settings: SettingsDep, key: Annotated[str | None, Depends(_admin_key_header)]
) -> None:
    """PUT endpoints need X-Admin-Key equal to ORACLE_ADMIN_KEY; unset, they are disabled."""
    if settings.admin_key is None:
        raise HTTPException(
            status.HTTP_403_FORBIDDEN,
            "admin endpoints are disabled: start the service with ORACLE_ADMIN_KEY set",
        )
    if key is None:
        raise HTTPException(status.HTTP_401_UNAUTHORIZED, "missing X-Admin-Key header")
    if not _same(key, settings.admin_key.get_secret_value()):
        raise HTTPException(status.HTTP_403_FORBIDDEN, "wrong X-Admin-Key")


AdminKey = Depends(require_admin_key)


def chain_of(request: Request) -> AnswerChain:
    """The answer chain; the request-only hot routes call this directly (see ``_route``)."""
    return request.app.state.chain


def chain_config_of(request: Request) -> ChainConfigStore:
    """Where ``PUT /backend`` stores the chain's configuration (this process's, or shared)."""
    stored: ChainConfigStore = request.app.state.chain_config
    return stored


async def get_chain(request: Request) -> AnswerChain:
    return chain_of(request)


async def get_ledger(request: Request) -> Ledger:
    ledger: Ledger | None = request.app.state.ledger
    if ledger is None:
        raise HTTPException(503, request.app.state.ledger_error or "no budget ledger")
    return ledger


async def get_jobs(request: Request) -> JobRunner:
    runner: JobRunner | None = request.app.state.jobs
    if runner is None:
        raise HTTPException(503, "label jobs need a usable cache directory")
    return runner


async def get_metrics(request: Request) -> Metrics:
    return request.app.state.metrics


async def get_history(request: Request) -> RateHistory:
    return request.app.state.history


ChainDep = Annotated[AnswerChain, Depends(get_chain)]
LedgerDep = Annotated[Ledger, Depends(get_ledger)]
JobsDep = Annotated[JobRunner, Depends(get_jobs)]
MetricsDep = Annotated[Metrics, Depends(get_metrics)]
HistoryDep = Annotated[RateHistory, Depends(get_history)]
