"""The API's documentation pages, ``/docs`` (Swagger UI) and ``/redoc``, with every file they
load served by the oracle itself.

FastAPI's own pages load Swagger UI and ReDoc from a CDN (and a favicon and fonts from other
sites), so they were blank on a machine without internet access (issue 27). Here the pages
point only at the oracle's own URLs: the OpenAPI schema and :data:`ASSETS`, where the files of
the ``fastapi-offline`` package are served (Swagger UI 5, which reads the OpenAPI 3.1 schemas
FastAPI writes — the 4.x of ``swagger-ui-bundle`` cannot — and ReDoc). Swagger UI's online
validator badge, which would send the schema's URL to swagger.io, is off. The pages and their
files need the API key like every route but ``/health`` and ``/dashboard``.
"""

from __future__ import annotations

from importlib.util import find_spec
from pathlib import Path

from fastapi import FastAPI, Request
from fastapi.openapi.docs import get_redoc_html, get_swagger_ui_html
from fastapi.responses import HTMLResponse
from fastapi.staticfiles import StaticFiles

#: Where the pages' scripts, styles and icon are served.
ASSETS = "/docs-assets"


def asset_directory() -> Path:
    """The installed Swagger UI and ReDoc files (``fastapi_offline/static``)."""
    spec = find_spec("fastapi_offline")
    if spec is None or spec.origin is None:
        raise RuntimeError(
            "the documentation pages need the fastapi-offline package (a dependency of the "
            "service: reinstall it with scripts/install.sh)"
        )
    return Path(spec.origin).parent / "static"


def add_docs(app: FastAPI) -> None:
    """Serve ``/docs`` and ``/redoc`` from ``app`` (built with ``docs_url=None`` and
    ``redoc_url=None``), their files under :data:`ASSETS`."""
    app.mount(ASSETS, StaticFiles(directory=asset_directory()), name="docs-assets")
    openapi_url = app.openapi_url or "/openapi.json"

    async def swagger_ui(request: Request) -> HTMLResponse:
        root = request.scope.get("root_path", "")
        return get_swagger_ui_html(
            openapi_url=root + openapi_url,
            title=f"{app.title} - Swagger UI",
            swagger_js_url=f"{root}{ASSETS}/swagger-ui-bundle.js",
            swagger_css_url=f"{root}{ASSETS}/swagger-ui.css",
            swagger_favicon_url=f"{root}{ASSETS}/favicon.png",
            swagger_ui_parameters={"validatorUrl": None},
        )

    async def redoc(request: Request) -> HTMLResponse:
        root = request.scope.get("root_path", "")
        return get_redoc_html(
            openapi_url=root + openapi_url,
            title=f"{app.title} - ReDoc",
            redoc_js_url=f"{root}{ASSETS}/redoc.standalone.js",
            redoc_favicon_url=f"{root}{ASSETS}/favicon.png",
            with_google_fonts=False,
        )

    # Plain routes, as FastAPI adds its own pages: not operations of the API.
    app.add_route("/docs", swagger_ui, include_in_schema=False)
    app.add_route("/redoc", redoc, include_in_schema=False)
