"""FastAPI dependencies: settings, the answer chain, and the API / admin key checks."""

from __future__ import annotations

import secrets
from typing import Annotated

from fastapi import Depends, HTTPException, Request, status
from fastapi.security import APIKeyHeader

from oracle_service.chain import AnswerChain
from oracle_service.settings import Settings, get_settings

SettingsDep = Annotated[Settings, Depends(get_settings)]

_api_key_header = APIKeyHeader(name="X-API-Key", auto_error=False, scheme_name="ApiKey")
_admin_key_header = APIKeyHeader(name="X-Admin-Key", auto_error=False, scheme_name="AdminKey")


def _same(given: str, expected: str) -> bool:
    return secrets.compare_digest(given.encode(), expected.encode())


def require_api_key(
    settings: SettingsDep, key: Annotated[str | None, Depends(_api_key_header)]
) -> None:
    """With ORACLE_API_KEY set, every endpoint but /health needs a matching X-API-Key."""
    if settings.api_key is None:
        return
    if key is None:
        raise HTTPException(status.HTTP_401_UNAUTHORIZED, "missing X-API-Key header")
    if not _same(key, settings.api_key.get_secret_value()):
        raise HTTPException(status.HTTP_403_FORBIDDEN, "wrong X-API-Key")


def require_admin_key(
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


def get_chain(request: Request) -> AnswerChain:
    return request.app.state.chain


ChainDep = Annotated[AnswerChain, Depends(get_chain)]
ApiKey = Depends(require_api_key)
AdminKey = Depends(require_admin_key)
