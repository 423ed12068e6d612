"""FastAPI dependencies: settings, the answer chain, and the admin key check.

The API key (``X-API-Key``) is checked in :mod:`oracle_service.middleware`, for every route.
"""

from __future__ import annotations

import secrets
from typing import Annotated

from fastapi import Depends, HTTPException, Request, status
from fastapi.security import APIKeyHeader

from oracle_service.chain import AnswerChain
from oracle_service.settings import Settings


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


async def get_chain(request: Request) -> AnswerChain:
    return request.app.state.chain


ChainDep = Annotated[AnswerChain, Depends(get_chain)]
AdminKey = Depends(require_admin_key)
