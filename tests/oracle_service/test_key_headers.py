"""A key header sent twice is refused (issue 27, item 6): with two ``X-API-Key`` headers the last
one counted, with two ``X-Admin-Key`` headers the first; which one a proxy adds or a client
meant cannot be told. A real oracle process, over HTTP."""

from __future__ import annotations

import httpx
import pytest

from tests.conftest import highway_obs

pytestmark = pytest.mark.integration

KEY, ADMIN = "k3y", "adm1n"


def test_a_repeated_key_header_is_400_naming_it(oracle_server) -> None:
    server = oracle_server(
        ORACLE_CHAIN="cache,heuristic", ORACLE_API_KEY=KEY, ORACLE_ADMIN_KEY=ADMIN
    )
    with httpx.Client(base_url=server.url, timeout=30) as http:
        body = highway_obs()
        assert http.post("/recommend", json=body, headers={"X-API-Key": KEY}).status_code == 200
        for pair in ([("X-API-Key", "wrong"), ("X-API-Key", KEY)], [("X-API-Key", KEY)] * 2):
            twice = http.post("/recommend", json=body, headers=pair)
            assert twice.status_code == 400, twice.text
            assert twice.json()["detail"] == "more than one X-API-Key header: send it once"
        limits = {"limit_calls": 10}
        single = [("X-API-Key", KEY), ("X-Admin-Key", ADMIN)]
        assert http.put("/budget", json=limits, headers=single).status_code == 200
        for extra in ("wrong", ADMIN):
            twice = http.put("/budget", json=limits, headers=[*single, ("X-Admin-Key", extra)])
            assert twice.status_code == 400, twice.text
            assert twice.json()["detail"] == "more than one X-Admin-Key header: send it once"
        assert http.get("/health", headers=[("X-API-Key", KEY)] * 2).status_code == 400
        metrics = http.get("/metrics", headers={"X-API-Key": KEY}).text
    assert 'oracle_http_requests_total{route="/recommend",status="400"} 2.0' in metrics
