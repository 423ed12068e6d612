"""The oracle app in-process: ``create_app`` with its real lifespan, middleware and routes, and
no socket. :func:`async_app` for async tests (an ``httpx.AsyncClient`` on the ASGI app, on the
test's own event loop, so that many requests run at once), :func:`sync_app` for sync ones
(Starlette's ``TestClient``, which runs the app on a loop of its own).

Settings are given by name (``async_app(tmp_path, chain="cache,heuristic")``); the cache
directory defaults to ``<folder>/cache``. A test that needs a real server, a real port or a
real process uses :mod:`tests.helpers.processes` instead.
"""

from __future__ import annotations

import contextlib
from collections.abc import AsyncIterator, Iterator
from pathlib import Path
from typing import Any

import httpx
from fastapi import FastAPI
from fastapi.testclient import TestClient

from oracle_service.http.app import create_app
from oracle_service.settings import Settings

__all__ = ["async_app", "sync_app"]


def _app(folder: Path, settings: dict[str, Any]) -> FastAPI:
    settings.setdefault("cache_dir", folder / "cache")
    return create_app(Settings(**settings))


@contextlib.asynccontextmanager
async def async_app(
    folder: Path, **settings: Any
) -> AsyncIterator[tuple[httpx.AsyncClient, FastAPI]]:
    """The app and an ``httpx.AsyncClient`` on it (base URL ``http://oracle``), its lifespan
    started on this event loop and ended on exit."""
    app = _app(folder, settings)
    async with app.router.lifespan_context(app):
        transport = httpx.ASGITransport(app=app)
        async with httpx.AsyncClient(transport=transport, base_url="http://oracle") as http:
            yield http, app


@contextlib.contextmanager
def sync_app(folder: Path, **settings: Any) -> Iterator[TestClient]:
    """Starlette's ``TestClient`` on the app, its lifespan started (and ended on exit)."""
    with TestClient(_app(folder, settings)) as client:
        yield client
