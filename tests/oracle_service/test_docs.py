"""``/docs`` and ``/redoc`` work offline: every file they load is the oracle's own (issue 27).

FastAPI's pages loaded Swagger UI from a CDN, so ``/docs`` was blank without internet access.
Against a real oracle process: the pages name no other site, and each URL they name answers
200 from the oracle with a script, a style sheet, an image or the schema.
"""

from __future__ import annotations

import re

import httpx
import pytest

pytestmark = pytest.mark.integration

_URLS = re.compile(r"""(?:src|href|spec-url)="([^"]+)"|url: '([^']+)'""")
KINDS = {
    ".js": "javascript",
    ".css": "text/css",
    ".png": "image/png",
    ".json": "application/json",
}


@pytest.mark.parametrize("page", ["/docs", "/redoc"])
def test_the_documentation_loads_nothing_from_elsewhere(oracle_server, page: str) -> None:
    server = oracle_server(ORACLE_CHAIN="cache,heuristic")
    html = httpx.get(server.url + page, timeout=30)
    assert html.status_code == 200 and html.headers["content-type"].startswith("text/html")
    assert not re.search(r"(?:https?:)?//[a-z0-9.-]+\.[a-z]{2,}", html.text), html.text
    urls = [a or b for a, b in _URLS.findall(html.text)]
    kinds = {url.rsplit(".", 1)[-1] for url in urls}
    assert {"js", "json"} <= kinds and (page != "/docs" or "css" in kinds), urls
    for url in urls:
        assert url.startswith("/") and not url.startswith("//"), url
        got = httpx.get(server.url + url, timeout=30)
        assert got.status_code == 200, (url, got.status_code)
        kind = KINDS["." + url.rsplit(".", 1)[-1]]
        assert kind in got.headers["content-type"], (url, got.headers["content-type"])
        assert len(got.content) > 100, url
    if page == "/docs":
        assert '"validatorUrl": null' in html.text  # no badge fetched from swagger.io
